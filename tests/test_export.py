"""`rrlbench export`: a small real store exported both ways and read back with TensorBoard's and MLflow's own readers."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from conftest import cli, private_net_available, tree_digest
from harness.export import MLFLOW_ENV, export, tag

RUNS = {  # one run per case: an episode budget, a step budget, a config and a text column (stage)
    "episodes": ["expert", "--env", "fetch-pick-place", "--episodes", "4", "--eval-every", "2"],
    "steps": ["random", "--env", "cartpole", "--steps", "300", "--eval-every", "100"],
    "config": ["bc-e2e", "--env", "fetch-pick-place", "--episodes", "4", "--eval-every", "2", "--eval-episodes", "1"],
}
EXPERIMENT = """name = "tiny-export"
seeds = 2
default_profile = "quick"

[[grid]]
algorithms = ["expert"]
env = "fetch-pick-place"
rewards = ["sparse"]

[profiles.quick]
episodes = 4
eval_every = 2
"""


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """(results folder, {case: run folder})."""
    res = tmp_path_factory.mktemp("store") / "results"
    folders = {}
    for case, args in RUNS.items():
        done = cli("run", *args, "--results", str(res))
        assert done.returncode == 0, done.stderr
        folders[case] = res / "runs" / done.stdout.split()[1].rstrip(":")
        assert folders[case].is_dir(), done.stdout
    return res, folders


@pytest.fixture
def mlflow_env(monkeypatch):
    """The settings the exporter runs MLflow with, for this test only (read back in this process)."""
    for key, value in MLFLOW_ENV.items():
        monkeypatch.setenv(key, value)


def rows(folder):
    with (folder / "metrics.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def expected(folder, column):
    """(step, value) of every filled cell of a metrics.csv column, at the run's budget unit."""
    step = "env_step" if json.loads((folder / "spec.json").read_text())["spec"]["steps"] else "episode"
    return [(int(r[step]), float(r[column])) for r in rows(folder) if r[column] != ""]


def numeric_columns(folder):
    return [c for c in rows(folder)[0] if c not in ("episode", "env_step", "wall_s", "stage")]


def summary(folder):
    return json.loads((folder / "summary.json").read_text())


def accumulator(folder):
    ea = EventAccumulator(str(folder), size_guidance={"scalars": 0, "tensors": 0})
    ea.Reload()
    return ea


def test_tensorboard_scalars_are_metrics_csv_at_the_budget_unit(store, tmp_path):
    _, folders = store
    out = tmp_path / "tb"
    written = export(list(folders.values()), "tensorboard", out)
    assert written == [out / f.name for f in folders.values()]
    for case, folder in folders.items():
        ea = accumulator(out / folder.name)
        filled = [c for c in numeric_columns(folder) if expected(folder, c)]  # a column with no values has no scalar
        assert {t for t in ea.Tags()["scalars"] if not t.startswith("final/")} == {tag(c) for c in filled}  # nor a text column
        for column in filled:
            events = ea.Scalars(tag(column))
            assert [(e.step, e.value) for e in events] == [(s, pytest.approx(v, rel=1e-6)) for s, v in expected(folder, column)]
        walls = [e.wall_time for e in ea.Scalars(tag(numeric_columns(folder)[0]))]
        seconds = [float(r["wall_s"]) for r in rows(folder) if r[numeric_columns(folder)[0]] != ""]
        assert [w - walls[0] for w in walls] == pytest.approx([s - seconds[0] for s in seconds], abs=1e-3)
        final = summary(folder)
        last = "env_steps" if case == "steps" else "episodes"
        for key in ("success_rate", "return_mean", "episodes", "env_steps"):
            if key in final:
                (event,) = ea.Scalars(f"final/{key}")
                assert (event.step, event.value) == (final[last], pytest.approx(final[key], rel=1e-6))
        spec_text = ea.Tensors("rrlbench/spec/text_summary")[0].tensor_proto.string_val[0].decode()
        assert json.loads(spec_text) == json.loads((folder / "spec.json").read_text())["spec"]
        provenance = json.loads(ea.Tensors("rrlbench/provenance/text_summary")[0].tensor_proto.string_val[0].decode())
        assert provenance["git_commit"] == json.loads((folder / "spec.json").read_text())["provenance"]["git_commit"]
    steps = [s for s, _ in expected(folders["steps"], "return_mean")]
    assert steps == [int(r["env_step"]) for r in rows(folders["steps"])] and steps[-1] >= 300  # env steps, not episodes
    assert {"eval/success_rate", "train/mse"} <= set(accumulator(out / folders["config"].name).Tags()["scalars"])


def test_tensorboard_hparams_carry_the_spec(store, tmp_path):
    from tensorboard.plugins.hparams import metadata

    _, folders = store
    out = tmp_path / "tb"
    export([folders["config"]], "tensorboard", out)
    ea = accumulator(out / folders["config"].name)
    content = ea.SummaryMetadata(metadata.SESSION_START_INFO_TAG).plugin_data.content
    hparams = metadata.parse_session_start_info_plugin_data(content).hparams
    assert hparams["algorithm"].string_value == "bc-e2e"
    assert hparams["config.lr"].number_value == pytest.approx(1e-4)
    assert hparams["config.eval_only"].HasField("bool_value") and not hparams["config.eval_only"].bool_value
    assert "steps" not in hparams  # None settings are left out


def test_mlflow_run_has_params_metric_history_and_provenance_tags(store, tmp_path, mlflow_env):
    from mlflow import MlflowClient

    _, folders = store
    out = tmp_path / "ml"
    export(list(folders.values()), "mlflow", out)
    client = MlflowClient(tracking_uri=out.as_uri())
    experiment = client.get_experiment_by_name("rrlbench")
    found = {r.info.run_name: r for r in client.search_runs([experiment.experiment_id])}
    assert set(found) == {f.name for f in folders.values()}
    for folder in folders.values():
        run, doc = found[folder.name], json.loads((folder / "spec.json").read_text())
        assert run.info.status == "FINISHED"
        assert run.data.params["algorithm"] == doc["spec"]["algorithm"] and run.data.params["seed"] == "0"
        for column in numeric_columns(folder):
            history = client.get_metric_history(run.info.run_id, tag(column))
            assert [(m.step, m.value) for m in history] == expected(folder, column)
        first = client.get_metric_history(run.info.run_id, tag(numeric_columns(folder)[0]))
        assert first[0].timestamp - run.info.start_time == round(float(rows(folder)[0]["wall_s"]) * 1000)
        final = summary(folder)
        assert run.data.metrics["final/env_steps"] == final["env_steps"]
        assert run.info.end_time - run.info.start_time == round(final["wall_s"] * 1000)
        prov = doc["provenance"]
        assert run.data.tags["mlflow.source.git.commit"] == prov["git_commit"]
        assert run.data.tags["rrlbench.run_id"] == folder.name
        assert run.data.tags["python"] == prov["python"] and run.data.tags["cpu"] == prov["cpu"]
        assert run.data.tags["package.torch"] == prov["packages"]["torch"]
    params = found[folders["config"].name].data.params
    assert params["config.lr"] == "0.0001" and params["config.hidden"] == "128" and params["config.eval_only"] == "false"
    assert "episodes" not in found[folders["steps"].name].data.params


def test_exporting_again_replaces_each_run(store, tmp_path, mlflow_env):
    from mlflow import MlflowClient
    from mlflow.entities import ViewType

    _, folders = store
    folder = folders["episodes"]
    export([folder], "tensorboard", tmp_path / "tb")
    export([folder], "mlflow", tmp_path / "ml")
    (tmp_path / "tb" / f".{folder.name}.killed.tmp").mkdir()  # what an export killed midway leaves
    export([folder], "tensorboard", tmp_path / "tb")
    export([folder], "mlflow", tmp_path / "ml")
    assert sorted(p.name for p in (tmp_path / "tb").iterdir()) == [folder.name]  # no temporary folders left
    assert len(list((tmp_path / "tb" / folder.name).iterdir())) == 1
    events = accumulator(tmp_path / "tb" / folder.name).Scalars("eval/success_rate")
    assert [e.step for e in events] == [s for s, _ in expected(folder, "success_rate")]
    client = MlflowClient(tracking_uri=(tmp_path / "ml").as_uri())
    experiment = client.get_experiment_by_name("rrlbench")
    (run,) = client.search_runs([experiment.experiment_id], run_view_type=ViewType.ALL)
    assert len(client.get_metric_history(run.info.run_id, "eval/success_rate")) == len(rows(folder))
    assert sorted(p.name for p in (tmp_path / "ml" / experiment.experiment_id).iterdir()) == sorted([run.info.run_id, "meta.yaml"])


def test_experiment_target_exports_its_runs(tmp_path):
    res = tmp_path / "results"
    path = tmp_path / "tiny.toml"
    path.write_text(EXPERIMENT)
    done = cli("reproduce", str(path), "--results", str(res), "--workers", "1", "--no-report")
    assert done.returncode == 0, done.stderr
    ids = sorted(p.name for p in (res / "runs").iterdir())
    assert len(ids) == 2
    before = tree_digest(res)
    out = cli("export", str(path), "--to", "tensorboard", "--results", str(res), cwd=tmp_path)  # default folder
    assert out.returncode == 0, out.stderr
    tb = tmp_path / "exports" / "tiny-export" / "tensorboard"
    assert sorted(p.name for p in tb.iterdir()) == ids
    assert out.stdout.startswith("exported 2 run(s) of tiny-export:")
    assert out.stdout.endswith(f"open with: tensorboard --logdir {Path('exports/tiny-export/tensorboard')}\n")
    ml = tmp_path / "ml"
    out = cli("export", str(path), "--to", "mlflow", "--out", str(ml), "--results", str(res), private_net=private_net_available())
    assert out.returncode == 0, out.stderr  # offline: no tracking server, no network (loopback only where unshare works)
    assert out.stdout.count("\n") == 1 and f"--backend-store-uri {ml.as_uri()}" in out.stdout
    assert tree_digest(res) == before  # the store is only read
    read = (
        "import sys, mlflow; c = mlflow.MlflowClient(tracking_uri=sys.argv[1]); e = c.get_experiment_by_name('tiny-export');"
        "[print(r.info.run_name, r.data.tags['rrlbench.profile'], r.data.params['profile']) for r in c.search_runs([e.experiment_id])]"
    )
    env = {**os.environ, **MLFLOW_ENV}
    reader = subprocess.run([sys.executable, "-c", read, ml.as_uri()], capture_output=True, text=True, env=env, timeout=120)
    assert reader.returncode == 0, reader.stderr
    assert sorted(reader.stdout.splitlines()) == [f"{rid} quick quick" for rid in ids]


@pytest.mark.parametrize(
    "args, message",
    [
        (["nope-not-a-run"], "no run or experiment named 'nope-not-a-run'"),
        (["fig12", "--to", "wandb"], "invalid choice: 'wandb'"),
        (["fig12"], "experiment fig12 has no runs in"),
    ],
)
def test_bad_input_is_one_sentence_exit_2(store, tmp_path, args, message):
    res, _ = store
    if "--to" not in args:
        args = [*args, "--to", "mlflow"]
    out = cli("export", *args, "--results", str(res), "--out", str(tmp_path / "out"))
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert message in out.stderr and out.stderr.count("\n") == 1 and "Traceback" not in out.stderr
    assert out.stdout == "" and not (tmp_path / "out").exists()


def test_an_unfinished_run_is_refused(store, tmp_path):
    res, folders = store
    copy = tmp_path / "results" / "runs" / folders["episodes"].name
    copy.mkdir(parents=True)
    for name in ("spec.json", "metrics.csv"):  # no summary.json: the run never finished
        (copy / name).write_bytes((folders["episodes"] / name).read_bytes())
    out = cli("export", copy.name, "--to", "tensorboard", "--results", str(tmp_path / "results"), "--out", str(tmp_path / "out"))
    assert out.returncode == 2 and out.stderr.strip() == f"rrlbench: error: run {copy.name} cannot be exported: it is not complete"


@pytest.mark.parametrize("to, library", [("tensorboard", "tensorboard"), ("mlflow", "mlflow-skinny")])
def test_a_missing_library_is_one_sentence(store, tmp_path, to, library):
    res, folders = store
    blocked = "tensorboard" if to == "tensorboard" else "mlflow"
    code = f"import sys; sys.modules[{blocked!r}] = None; from harness.cli import main; sys.exit(main(sys.argv[1:]))"
    args = ["export", folders["episodes"].name, "--to", to, "--results", str(res), "--out", str(tmp_path / "out")]
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stderr == f"rrlbench: error: the {to} export needs {library}: pip install 'rrlbench[export]'\n"
    assert not (tmp_path / "out").exists()
