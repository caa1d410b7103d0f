"""Executors: the proposal job, the sequential executor, and the Ray executor against a local 2-CPU Ray instance
(same widths as sequential, retries of killed workers, failed proposals, timeouts, interrupts)."""

import os
import pickle
import signal
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch
from toys import TinyEncoderDecoder, ToyTask

import netadapt.pruning.engine
from netadapt import NetAdapt, create_model, create_oracle, create_task, load_config
from netadapt.errors import ConfigError
from netadapt.oracles.macs import MacsOracle
from netadapt.plugins.executors import create_executor
from netadapt.pruning.batchnorm import reestimate_batchnorm, train_batches
from netadapt.pruning.executors import SequentialExecutor
from netadapt.pruning.finetune import finetune
from netadapt.pruning.groups import channel_groups
from netadapt.pruning.proposal import IterationContext, Proposal, ProposalJob, evaluate_proposal
from netadapt.pruning.uniform_baselines import uniform_baseline
from netadapt.runs.config import ExecutorConfig, config_from_dict

EXAMPLE = torch.randn(1, 3, 16, 16)

# The quick FastDepth experiment scaled down to seconds: half the channels, 64x64 scenes, a few pretraining and
# fine-tune steps, two iterations. RMSE as the metric: continuous, so proposals do not tie.
QUICK = ["model.checkpoint=null", "resource.oracle=macs", "netadapt.top_k=null",
         "model.widths=[16,32,64,64,128,128,256,256,256,256,256,256,512,512,256,128,64,32,16]",
         "input_size=[64,64]", "device=cpu", "data.train_samples=32", "data.val_samples=16", "data.test_samples=8",
         "pretrain.steps=10", "netadapt.max_iterations=2", "netadapt.short_term.steps=2",
         "netadapt.long_term.steps=0", "netadapt.uniform_baseline=[]", "resource.warmup=0", "resource.repeats=3",
         "resource.budget=0.82", "task.metric=rmse"]


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Every proposal here runs with one torch thread, in the driver as in each Ray worker: results then agree
    bit for bit (thread counts change the order of float sums), and two cores are not oversubscribed."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def toy_config(**netadapt_settings):
    settings = {"granularity": 4, "min_channels": 4, "initial_reduction": 0.05, "decay": 0.9, "max_iterations": 2,
                "short_term": {"steps": 2, "batch_size": 8, "lr": 0.01}, "long_term": {"steps": 0}}
    settings.update(netadapt_settings)
    return config_from_dict({"input_size": [32, 32], "device": "cpu", "pretrain": {"steps": 0},
                             "resource": {"budget": 0.75}, "netadapt": settings})


def toy_engine(cfg, executor=None):
    torch.manual_seed(0)
    return NetAdapt(TinyEncoderDecoder(), ToyTask(), MacsOracle((16, 16)), cfg, executor=executor, progress=False,
                    example_inputs=EXAMPLE)


class ReversedExecutor:
    """Finishes the jobs in the opposite order, as a parallel executor may."""

    remote = False

    def map(self, fn, jobs, shared):
        yield from reversed(list(SequentialExecutor().map(fn, jobs, shared)))


class RemoteSequentialExecutor(SequentialExecutor):
    """Runs in this process, but is treated as running elsewhere: no task object, parent on the CPU."""

    remote = True


# ----- without Ray ----------------------------------------------------------------------------------------------


def test_sequential_executor_returns_errors_and_raises_keyboard_interrupt():
    def fn(job, shared):
        if job == "bad":
            raise ValueError("bad job")
        if job == "stop":
            raise KeyboardInterrupt
        return job * shared

    results = list(SequentialExecutor().map(fn, ["a", "bad", "b"], 2))
    assert [job for job, _ in results] == ["a", "bad", "b"]
    assert results[0][1] == "aa" and isinstance(results[1][1], ValueError) and results[2][1] == "bb"
    with pytest.raises(KeyboardInterrupt):
        list(SequentialExecutor().map(fn, ["a", "stop", "b"], 2))


def test_a_proposal_job_gives_the_same_outcome_after_a_pickle_round_trip():
    torch.manual_seed(0)
    cfg = toy_config()
    parent, task = TinyEncoderDecoder(), ToyTask()
    group = channel_groups(parent, EXAMPLE)[0]
    job = ProposalJob(Proposal(0, group.name, 0, group.width - 8, 0.0), group, seed=7)
    here = evaluate_proposal(job, IterationContext(parent=parent, config=cfg, task=task))
    there = evaluate_proposal(*pickle.loads(pickle.dumps((job, IterationContext(parent, cfg, task)))))
    assert here.metrics == there.metrics
    assert all(torch.equal(a, b) for a, b in zip(here.model.state_dict().values(),
                                                 there.model.state_dict().values()))
    assert channel_groups(parent, EXAMPLE)[0].width == group.width  # the parent is left unpruned


def test_selection_does_not_depend_on_the_order_proposals_finish(tmp_path):
    in_order = toy_engine(toy_config()).run(tmp_path / "in-order")
    reversed_ = toy_engine(toy_config(), executor=ReversedExecutor()).run(tmp_path / "reversed")
    assert reversed_.widths == in_order.widths
    pd.testing.assert_frame_equal(in_order.history.drop(columns="seconds"),
                                  reversed_.history.drop(columns="seconds"))


def test_a_remote_executor_refuses_a_task_the_config_does_not_build(tmp_path):
    with pytest.raises(ConfigError, match=r"executor.name=sequential: workers build the task from the config, and "
                                          r"task.name=depth builds DepthTask, not the ToyTask given to NetAdapt; "
                                          r"set task.factory"):
        toy_engine(toy_config(), executor=RemoteSequentialExecutor()).run(tmp_path / "run")
    assert not (tmp_path / "run").exists()  # refused before any work


@pytest.mark.slow  # over 10 s; run with -m slow
def test_a_remote_executor_runs_jobs_from_the_config_alone(tmp_path, monkeypatch):
    seen = []

    def evaluate(job, context):
        seen.append((context.task, {t.device.type for t in context.parent.state_dict().values()}))
        return evaluate_proposal(job, context)

    monkeypatch.setattr(netadapt.pruning.engine, "evaluate_proposal", evaluate)
    cfg = load_config("experiments/fastdepth-quick.yaml", [*QUICK, "netadapt.max_iterations=1",
                                                            "netadapt.short_term.steps=1", "pretrain.steps=0"])
    NetAdapt(create_model(cfg), create_task(cfg), create_oracle(cfg), cfg, executor=RemoteSequentialExecutor(),
             progress=False).run(tmp_path / "run")
    assert seen and all(task is None and devices == {"cpu"} for task, devices in seen)
    assert (pd.read_csv(tmp_path / "run" / "proposals.csv")["status"] == "done").all()


def test_the_ray_executor_without_ray_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    cfg = config_from_dict({"executor": {"name": "ray"}})
    with pytest.raises(ConfigError, match=r"executor.name=ray: Ray is not installed; pip install 'netadapt\[ray\]'"):
        create_executor(cfg)


def test_the_ray_executor_refuses_cuda_without_gpus():
    cfg = config_from_dict({"device": "cuda", "executor": {"name": "ray"}})
    with pytest.raises(ConfigError, match=r"executor.num_gpus: 0, but device=cuda"):
        create_executor(cfg)


def batchnorm_statistics(model):
    return [t for name, t in model.state_dict().items() if name.endswith(("running_mean", "running_var"))]


def test_reestimate_bn_scores_a_fine_tuned_proposal_on_the_screens_batchnorm_statistics(tmp_path):
    torch.manual_seed(0)
    parent, task = TinyEncoderDecoder(), ToyTask()
    group = channel_groups(parent, EXAMPLE)[0]
    job = ProposalJob(Proposal(0, group.name, 0, group.width - 8, 0.0), group, seed=7)
    plain = evaluate_proposal(job, IterationContext(parent, toy_config(bn_batches=2), task))
    cfg = toy_config(bn_batches=2, reestimate_bn=True)
    scored = evaluate_proposal(job, IterationContext(parent, cfg, task))
    weights = [name for name in scored.model.state_dict() if not name.endswith(("running_mean", "running_var",
                                                                                 "num_batches_tracked"))]
    assert all(torch.equal(scored.model.state_dict()[n], plain.model.state_dict()[n]) for n in weights)
    assert not all(torch.equal(a, b) for a, b in zip(batchnorm_statistics(scored.model),
                                                     batchnorm_statistics(plain.model)))
    reestimate_batchnorm(plain.model, train_batches(task, 8, 2, cfg.seed))  # the screen's batches
    assert all(torch.equal(a, b) for a, b in zip(batchnorm_statistics(scored.model),
                                                 batchnorm_statistics(plain.model)))
    assert scored.metrics == task.evaluate(plain.model, "val")
    # The trajectory's uniform points are scored the same way.
    rows = {}
    for setting in (False, True):
        torch.manual_seed(0)
        reference = TinyEncoderDecoder()
        cfg = toy_config(bn_batches=2, reestimate_bn=setting, uniform_baseline=[0.5])
        path = tmp_path / f"baseline-{setting}.csv"
        rows[setting] = uniform_baseline(path, reference, EXAMPLE, cfg, task, torch.device("cpu"), finetune,
                                         1.0, lambda m: 0.5, None)[0]
    assert rows[True]["val_score"] != rows[False]["val_score"]


# ----- on a local Ray instance ----------------------------------------------------------------------------------


@pytest.mark.slow  # over 10 s; run with -m slow
def test_the_ray_executor_stops_the_instance_it_started_and_keeps_the_sigterm_handler():
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        pytest.skip("needs a process that has no Ray instance yet")

    def on_sigterm(signum, frame):  # stands for netadapt's clean-stop handler
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        executor = ray_executor()
        assert dict(executor.map(lambda job, shared: job * shared, [1, 2], 10)) == {1: 10, 2: 20}
        assert signal.getsignal(signal.SIGTERM) is on_sigterm  # ray.init would have put sys.exit there
        executor.close()
        assert not ray.is_initialized()
    finally:
        signal.signal(signal.SIGTERM, previous)



@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, logging_level="warning", include_dashboard=False)
    yield ray
    ray.shutdown()


def quick_run(out, *overrides):
    cfg = load_config("experiments/fastdepth-quick.yaml", [*QUICK, *overrides])
    torch.manual_seed(0)
    return NetAdapt(create_model(cfg), create_task(cfg), create_oracle(cfg), cfg, progress=False).run(out)


@pytest.fixture(scope="module")
def sequential_run(ray_instance, tmp_path_factory):
    out = tmp_path_factory.mktemp("sequential")
    return quick_run(out), out


def proposals(run_dir):
    return pd.read_csv(Path(run_dir) / "proposals.csv").sort_values(["iteration", "group"]).reset_index(drop=True)


@pytest.mark.slow  # over 10 s; run with -m slow
def test_quick_fastdepth_reaches_the_same_widths_on_ray_as_sequentially(sequential_run, tmp_path):
    clean, clean_dir = sequential_run
    ray_result = quick_run(tmp_path / "ray", "executor.name=ray")
    assert len(clean.history) == 2 and len(proposals(clean_dir)) > 10
    assert ray_result.widths == clean.widths
    pd.testing.assert_frame_equal(ray_result.history.drop(columns="seconds"), clean.history.drop(columns="seconds"))
    a, b = proposals(clean_dir), proposals(tmp_path / "ray")
    assert list(a["group"]) == list(b["group"]) and list(a["score"]) == list(b["score"])  # bit for bit


def dies_on_first_attempt(group, markers):
    def evaluate(job, context):  # a closure: shipped to the worker by value
        marker = Path(markers) / f"{job.proposal.iteration}-{job.proposal.group}"
        if job.proposal.group == group and not marker.exists():
            marker.touch()
            os._exit(1)  # the worker process dies mid-task
        return evaluate_proposal(job, context)

    return evaluate


def always_dies(group):
    def evaluate(job, context):
        if job.proposal.group == group:
            os._exit(1)
        return evaluate_proposal(job, context)

    return evaluate


@pytest.mark.slow  # over 10 s; run with -m slow
def test_a_killed_worker_is_retried_and_the_run_completes(sequential_run, tmp_path, monkeypatch):
    clean, clean_dir = sequential_run
    victim = proposals(clean_dir)["group"][0]
    monkeypatch.setattr(netadapt.pruning.engine, "evaluate_proposal", dies_on_first_attempt(victim, tmp_path))
    result = quick_run(tmp_path / "ray", "executor.name=ray", "executor.max_retries=1")
    assert (tmp_path / f"0-{victim}").exists()  # the first attempt did die
    assert (proposals(tmp_path / "ray")["status"] == "done").all()
    assert result.widths == clean.widths


@pytest.mark.slow  # over 10 s; run with -m slow
def test_a_task_that_always_dies_ends_as_a_failed_proposal(sequential_run, tmp_path, monkeypatch):
    _, clean_dir = sequential_run
    victim = proposals(clean_dir)["group"][0]
    monkeypatch.setattr(netadapt.pruning.engine, "evaluate_proposal", always_dies(victim))
    result = quick_run(tmp_path / "ray", "executor.name=ray", "executor.max_retries=1",
                       "netadapt.max_iterations=1")
    rows = proposals(tmp_path / "ray").set_index("group")
    assert rows.loc[victim, "status"] == "failed"
    assert "its worker died" in rows.loc[victim, "error"] and "on all 2 attempts" in rows.loc[victim, "error"]
    assert (rows.drop(index=victim)["status"] == "done").all()
    assert len(result.history) == 1 and result.history.loc[0, "group"] != victim


def ray_executor(**settings):
    from netadapt.pruning.ray_executor import RayExecutor

    return RayExecutor(ExecutorConfig(name="ray", **settings))


@pytest.mark.slow  # timing-based: on a loaded 2-core host the quick task's worker can take over 4 s to start
def test_a_task_past_the_timeout_is_killed_retried_and_failed_not_waited_for(ray_instance):
    def fn(job, shared):
        if job == "hangs":
            time.sleep(600)
        return job

    start = time.monotonic()
    results = dict(ray_executor(timeout_s=4, max_retries=1).map(fn, ["hangs", "quick"], None))
    assert results["quick"] == "quick"
    assert "ran past executor.timeout_s=4 s on all 2 attempts" in str(results["hangs"])
    assert time.monotonic() - start < 60


def test_an_exception_in_a_task_is_returned_once_not_retried(ray_instance, tmp_path):
    def fn(job, shared):
        (Path(shared) / f"attempt-{time.monotonic_ns()}").touch()
        raise ValueError(f"bad proposal {job}")

    [(job, outcome)] = list(ray_executor(max_retries=2).map(fn, [3], str(tmp_path)))
    assert isinstance(outcome, ValueError) and "bad proposal 3" in str(outcome)
    assert len(list(tmp_path.glob("attempt-*"))) == 1


def test_closing_the_results_early_stops_the_tasks_still_running(ray_instance, tmp_path):
    def fn(job, shared):
        if job > 0:  # still running until released (or 60 s), however slowly a loaded machine starts job 0
            deadline = time.time() + 60
            while not (Path(shared) / "release").exists() and time.time() < deadline:
                time.sleep(0.1)
            (Path(shared) / f"finished-{job}").touch()
        return job

    results = ray_executor().map(fn, [0, 1, 2, 3], str(tmp_path))
    assert next(results) == (0, 0)
    results.close()  # what an interrupted iteration does (the engine closes it in a finally)
    (tmp_path / "release").touch()  # a task that was not stopped finishes now
    time.sleep(5)
    assert not list(tmp_path.glob("finished-*"))


class InterruptAfter:
    """Wraps an executor; raises KeyboardInterrupt in the driver after `n` proposals came back."""

    remote = True

    def __init__(self, inner, n):
        self.inner, self.n, self.count = inner, n, 0

    def map(self, fn, jobs, shared):
        for item in self.inner.map(fn, jobs, shared):
            yield item
            self.count += 1
            if self.count == self.n:
                raise KeyboardInterrupt


@pytest.mark.slow  # over 10 s; run with -m slow
def test_an_interrupted_ray_run_resumes_to_the_same_widths(sequential_run, tmp_path):
    clean, clean_dir = sequential_run
    first = int((proposals(clean_dir)["iteration"] == 0).sum())
    cfg = load_config("experiments/fastdepth-quick.yaml", [*QUICK, "executor.name=ray"])
    torch.manual_seed(0)
    model = create_model(cfg)
    engine = NetAdapt(model, create_task(cfg), create_oracle(cfg), cfg, progress=False,
                      executor=InterruptAfter(create_executor(cfg), n=first + 1))  # in the second iteration
    with pytest.raises(KeyboardInterrupt):
        engine.run(tmp_path / "ray")
    assert len(pd.read_csv(tmp_path / "ray" / "history.csv")) == 1
    torch.manual_seed(0)
    resumed = NetAdapt(create_model(cfg), create_task(cfg), create_oracle(cfg), cfg,
                       progress=False).run(tmp_path / "ray", resume=True)
    assert resumed.widths == clean.widths
    pd.testing.assert_frame_equal(resumed.history.drop(columns="seconds"), clean.history.drop(columns="seconds"))


def test_a_run_resumes_on_another_executor_but_not_with_another_result_setting(tmp_path):
    from netadapt.errors import ConfigError
    from netadapt.runs.config import config_from_dict, dump_config
    from netadapt.runs.rundir import RunDir

    sequential = config_from_dict({"seed": 1})
    on_ray = config_from_dict({"seed": 1, "executor": {"name": "ray", "num_cpus": 2}})
    rd = RunDir(tmp_path / "run")
    rd.prepare(resume=False, force=False, config_text=dump_config(sequential))
    rd.prepare(resume=True, force=False, config_text=dump_config(on_ray))
    with pytest.raises(ConfigError, match="the config differs from the one this run started with"):
        rd.prepare(resume=True, force=False, config_text=dump_config(config_from_dict({"seed": 2})))
