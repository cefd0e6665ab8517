"""Bad arguments of `python -m benchmarks run` give clear errors naming the parameter."""

import pytest

from benchmarks.cli import main
from benchmarks.config import parse_overrides, resolve_algo, resolve_env


def _run_args(tmp_path, *extra):
    return ["run", "--out", str(tmp_path / "r"), "--no-progress", *extra]


@pytest.mark.parametrize("argv, needle", [
    (["--algos", "ppo", "--envs", "mo-hopper-2d-v4", "--steps", "10"], "unknown algorithm 'ppo' in --algos"),
    (["--algos", "emos@nope", "--envs", "mo-hopper-2d-v4", "--steps", "10"], "unknown variant 'nope'"),
    (["--algos", "emos", "--envs", "mo-nothing-v0", "--steps", "10"], "unknown env 'mo-nothing-v0' in --envs"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--ref-point", "-100", "-100", "-100"],
     "--ref-point has 3 coordinates but mo-hopper-2d-v4 has 2 objectives"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--preset", "huge"], "unknown --preset 'huge'"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--set", "novelty_k=3"], "--set expects ALGO.KEY"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--set", "sac.lr=3"], "--set names unknown"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--protocol", "gama=1"], "--protocol expects"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--address", "x:1"], "--address needs --backend ray"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4"], "one of the arguments --steps --minutes is required"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "0"], "argument --steps: must be > 0"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--minutes", "1"], "not allowed with argument"),
])
def test_bad_run_arguments(tmp_path, capsys, argv, needle):
    with pytest.raises(SystemExit) as exc:
        main(_run_args(tmp_path, *argv))
    assert exc.value.code == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "r" / "runs").exists() or not list((tmp_path / "r" / "runs").iterdir())


def test_report_on_missing_folder(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["report", str(tmp_path / "none")])
    assert "is not a results folder" in capsys.readouterr().err


def test_resolution_order_defaults_preset_variant_override():
    spec = resolve_algo("emos@intermediate", "laptop", parse_overrides(["emos.novelty_k=5", "emos.train.x=[1, 2]"]))
    assert spec.label == "EMOS[intermediate]" and spec.key == "emos@intermediate"
    assert spec.params["steps_per_iteration"] == 512  # preset over the default 2048
    assert spec.params["warmup_iterations"] == 4
    assert spec.params["adaptive_mutation"] is False  # variant
    assert spec.params["novelty_k"] == 5  # --set
    assert spec.train == {"x": [1, 2]}
    assert resolve_algo("pgmorl").params["warmup_iterations"] == 80  # morl-baselines' default without preset


def test_env_protocol_presets():
    p = resolve_env("mo-hopper-2d-v4")
    assert p.ref_point == (-100.0, -100.0) and p.gamma == 0.99 and p.num_episodes == 5
    assert p.num_eum_weights == 50 and p.num_conditioned_weights == 100 and p.thesis_curves == "hopper"
    assert resolve_env("mo-hopper-v4").ref_point == (-100.0, -100.0, -100.0)
