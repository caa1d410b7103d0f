"""The front: the `netadapt` command's verbs (run, train, eval, profile, build-lut, plot, export) and what they
draw and write for a person. It may import every layer below; nothing below imports it."""
