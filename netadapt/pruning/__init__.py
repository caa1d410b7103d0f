"""The NetAdapt algorithm: channel groups and surgery, the reduction schedule, the width search, proposals and
their fine-tune, the loop, and the executors that run proposals (sequential, Ray). It sees models only as
nn.Modules and tasks only through the Task protocol: no model family, task or data set is imported here."""
