"""`eval --ray` and `sweep --ray` on a real Ray cluster on loopback that this module starts and stops.

One head node (2 CPUs) is shared by every test here (Ray's start-up is the slow part); it is
stopped at the end of the module and the last test checks that none of its processes is left.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

if importlib.util.find_spec("ray") is None:
    pytest.skip("the cluster extra (pip install 'lander-hil[cluster]') is not installed", allow_module_level=True)
# ray itself is imported only once the fixture has put the cluster's token in the environment:
# Ray reads RAY_AUTH_MODE / RAY_AUTH_TOKEN when it is first imported (the fixture refreshes it if
# another test imported it first).

from lander_hil.cli import main  # noqa: E402
from lander_hil.policy.model_file import SHIPPED_MODEL_PATH  # noqa: E402
from ray_cluster import LocalRayCluster  # noqa: E402

pytestmark = pytest.mark.slow

#: The shipped policy and a drone model given by path: both files must reach the workers as bytes.
EVAL_ARGS = ("--no-progress", "--controller", "policy", "--policy", str(SHIPPED_MODEL_PATH),
             "--scenarios", "spl,lmpl", "--trials", "2", "--seed", "5", "--plots", "1")
#: What must be equal between two runs of the same episodes (wall_s is the only per-run figure).
SAME = ("scenario", "trial", "episode_seed", "result", "pilot_outcome", "sim_time_s", "events")


@pytest.fixture(scope="module")
def cluster():
    c = LocalRayCluster(num_cpus=2)
    saved = {k: os.environ.get(k) for k in c.client_env}
    os.environ.update(c.client_env)
    if sys.modules.get("ray") is not None:
        # Ray was imported earlier in this process, before the token was in the environment: make it
        # read the environment again, as Ray itself does when it enables token auth (ray 2.60.0).
        from ray._raylet import AuthenticationTokenLoader, Config

        Config.initialize("")
        AuthenticationTokenLoader.instance().reset_cache()
    try:
        yield c
    finally:
        c.stop()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def eval_args(tmp_path_factory):
    """EVAL_ARGS with --drone FILE: a copy of a shipped drone model in a folder only this machine has."""
    from lander_hil.config.drone import shipped_drone_path

    drone = tmp_path_factory.mktemp("drone") / "lab_drone.yaml"
    drone.write_text(shipped_drone_path("cf21_mocap").read_text())
    return (*EVAL_ARGS, "--drone", str(drone))


@pytest.fixture(scope="module")
def reference(tmp_path_factory, eval_args):
    """The same episodes over two local worker processes (the --workers path)."""
    out = tmp_path_factory.mktemp("eval-workers")
    assert main(["eval", *eval_args, "--workers", "2", "--out", str(out)]) == 0
    return json.loads((out / "results.json").read_text())


def _episodes(doc):
    return [{k: e[k] for k in SAME} for e in doc["episodes"]]


def test_eval_over_ray_equals_eval_over_workers(cluster, eval_args, reference, tmp_path, capsys):
    assert main(["eval", *eval_args, "--ray", cluster.address, "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert _episodes(doc) == _episodes(reference)
    assert doc["summary"] == reference["summary"]
    assert doc["meta"]["ran_on"].startswith(f"Ray cluster {cluster.address} (2 CPUs")
    assert (tmp_path / "plots" / "lmpl-000.png").is_file()
    assert "Ray cluster" in capsys.readouterr().out


def _eval_killing_one_worker(cluster, eval_args, out: Path, *extra: str) -> tuple[int, list[int]]:
    """Run eval --ray in a thread; SIGKILL the first worker seen running an episode."""
    rc: list[int] = []
    runner = threading.Thread(target=lambda: rc.append(
        main(["eval", *eval_args, "--ray", cluster.address, "--out", str(out), *extra])))
    runner.start()
    killed: list[int] = []
    deadline = time.monotonic() + 120
    while runner.is_alive() and not killed and time.monotonic() < deadline:
        for pid in cluster.workers_running("fly_episode"):
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
            break
        time.sleep(0.005)
    runner.join(timeout=180)
    assert not runner.is_alive(), "eval --ray did not finish after a worker was killed"
    return rc[0], killed


def test_an_episode_lost_with_its_worker_is_retried_and_the_results_are_complete(cluster, eval_args, reference,
                                                                                 tmp_path):
    rc, killed = _eval_killing_one_worker(cluster, eval_args, tmp_path)
    assert killed, "no worker was seen running an episode"
    assert rc == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["meta"]["missing"] == []
    assert _episodes(doc) == _episodes(reference)


def test_without_retries_the_lost_episode_is_named_and_exit_1(cluster, eval_args, tmp_path, capsys):
    rc, killed = _eval_killing_one_worker(cluster, eval_args, tmp_path, "--ray-retries", "0")
    assert killed
    assert rc == 1
    err = capsys.readouterr().err
    doc = json.loads((tmp_path / "results.json").read_text())
    missing = doc["meta"]["missing"]
    assert len(missing) == 1 and len(doc["episodes"]) == 3
    name = f"{missing[0]['scenario']}#{missing[0]['trial']}"
    assert "1 of 4 episodes are missing" in err and name in err


TINY_SWEEP = """\
name: tiny
algo: ppo
base:
  steps: 768
  envs: 1
  checkpoint_every: 64
  eval_every: 100000          # no periodic evaluation: the end-of-run gate evaluation ranks the trials
  eval_episodes: 1
  hyper: {n_steps: 64, batch_size: 64, n_epochs: 1}
  env: {scenarios: [spl]}
grid:
  seed: [1, 2]
"""
REPO = Path(__file__).resolve().parents[1]


def _steps(checkpoint: Path) -> int:
    from lander_hil.cluster.sweep import _checkpoint_steps

    return _checkpoint_steps(checkpoint)


@pytest.mark.parametrize(("stop", "sigint_at_start"), [
    (signal.SIGINT, signal.SIG_DFL),     # Ctrl-C in a terminal
    (signal.SIGTERM, signal.SIG_IGN),    # `kill` on a sweep started in the background (SIGINT ignored there)
], ids=["ctrl-c", "sigterm-in-background"])
def test_a_two_trial_sweep_interrupted_resumes_and_writes_its_table(cluster, tmp_path, capsys, stop, sigint_at_start):
    sweep_file = tmp_path / "tiny.yaml"
    sweep_file.write_text(TINY_SWEEP)
    out = tmp_path / "sweep"
    argv = ["sweep", str(sweep_file), "--ray", cluster.address, "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    # SIGINT set as the case says, whatever this test run inherited: a run started in the background
    # (`... &`, nohup) ignores SIGINT, and a child that starts with SIGINT ignored never turns Ctrl-C
    # into KeyboardInterrupt
    driver = subprocess.Popen([sys.executable, "-m", "lander_hil", *argv], env=env, cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, sigint_at_start))
    try:
        deadline = time.monotonic() + 180
        while not list(out.glob("trials/t*/checkpoints/step_*.zip")) and time.monotonic() < deadline:
            assert driver.poll() is None, driver.communicate()
            time.sleep(0.05)
        driver.send_signal(stop)                           # on the sweep's driver, mid-training
        _, err = driver.communicate(timeout=120)
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    assert driver.returncode == 130, err[-2000:]
    assert "interrupted" in err and "Resume with: lander-hil sweep" in err
    stopped = [t for t in ("t000", "t001") if (out / "trials" / t / "latest.zip").is_file()
               and not (out / "trials" / t / "trial.json").exists()]
    assert stopped, "no trial was stopped with a checkpoint"
    assert all(_steps(out / "trials" / t / "latest.zip") < 768 for t in stopped)

    assert main(argv) == 0                                  # the same command resumes
    captured = capsys.readouterr()
    assert "t000" in captured.out and "t001" in captured.out and "seed=2" in captured.out
    for trial in ("t000", "t001"):
        folder = out / "trials" / trial
        for name in ("run.json", "latest.zip", "best.zip", "best.json", "learning_curve.csv", "trial.json"):
            assert (folder / name).is_file(), f"{trial}/{name}"
        assert list((folder / "checkpoints").glob("step_*.zip"))
        assert json.loads((folder / "trial.json").read_text())["steps"] >= 768
    for trial in stopped:                                   # continued from its checkpoint, not restarted
        assert len(json.loads((out / "trials" / trial / "run.json").read_text())["resumed"]) == 1
    results = json.loads((out / "results.json").read_text())
    assert sorted(r["id"] for r in results["trials"]) == ["t000", "t001"]
    assert all(r["status"] == "done" and 0.0 <= r["mean_success"] <= 1.0 for r in results["trials"])
    assert "| rank | trial |" in (out / "results.md").read_text()

    # run again: both finished, nothing is trained twice, the same table
    stamp = (out / "trials" / "t000" / "latest.zip").stat().st_mtime_ns
    assert main(argv) == 0
    assert "finished earlier" in capsys.readouterr().err
    assert (out / "trials" / "t000" / "latest.zip").stat().st_mtime_ns == stamp


def test_the_cluster_leaves_no_process_behind(cluster):
    """Runs last: stop the module's cluster here and look for anything of it still alive."""
    family = cluster.processes()
    assert family, "the cluster had no processes to check"
    cluster.stop()
    alive = [p for p in family if Path(f"/proc/{p}").exists() and
             Path(f"/proc/{p}/stat").read_text().split(") ")[-1][0] != "Z"]
    assert not alive and not cluster.leftovers(), f"left behind: {alive} {cluster.leftovers()}"
