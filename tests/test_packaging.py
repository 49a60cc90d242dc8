"""The distribution (issue 17 §4): `python -m build` makes an sdist and a wheel holding every
module and every package-data file under src/pglab, and the wheel, installed into a fresh
venv, runs ``pglab --help`` and a tiny `pglab.train` that reads its package data."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import textwrap
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Settings from tests/test_api.py's smallest PPO run, applied over the tuned CartPole-v1
# settings so the run also reads pglab/hyperparams/ppo.yml from the installed wheel.
TINY_PPO = {"n_steps": 64, "n_envs": 2, "minibatch_size": 64, "epochs": 1,
            "policy_hidden": [16], "value_hidden": [16]}


def _source_files() -> set[str]:
    """Every file the package is made of, relative to src/: modules and package data alike
    (a data file that pyproject's package-data misses fails the test, naming the file)."""
    src = ROOT / "src"
    return {p.relative_to(src).as_posix() for p in (src / "pglab").rglob("*")
            if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"}


def _run(cmd: list, **kw) -> subprocess.CompletedProcess:
    done = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert done.returncode == 0, f"{cmd} failed:\n{done.stdout}\n{done.stderr}"
    return done


def test_wheel_and_sdist_install_into_a_fresh_venv_and_train(tmp_path):
    # Build from a copy, so the build leaves no egg-info in the working tree; without
    # isolation, so no network is needed (setuptools and wheel are in the dev extra). `build`
    # makes the sdist first and the wheel from the unpacked sdist, so the wheel's contents
    # also check the sdist's.
    tree = tmp_path / "tree"
    shutil.copytree(ROOT / "src", tree / "src",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, tree / name)
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", dist, tree])
    [wheel], [sdist] = sorted(dist.glob("*.whl")), sorted(dist.glob("*.tar.gz"))

    expected = _source_files()
    assert "pglab/hyperparams/ppo.yml" in expected
    in_wheel = set(zipfile.ZipFile(wheel).namelist())
    assert expected - in_wheel == set(), "missing from the wheel"
    with tarfile.open(sdist) as tar:
        in_sdist = {n.split("/", 2)[2] for n in tar.getnames() if n.count("/") >= 2
                    and n.split("/", 2)[1] == "src"}
    assert expected - in_sdist == set(), "missing from the sdist"

    # A fresh venv (no pip: the dev venv's pip installs into it). The dependencies come
    # from the dev venv's site-packages through a .pth line placed after the venv's own
    # site-packages: a plain path, so the dev venv's .pth files, the editable install's
    # among them, are not processed, and pglab can only come from the wheel.
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv])
    python = venv / "bin" / "python"
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
                .stdout.strip())
    (site / "zz_pglab_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--no-deps",
          "--no-index", "--no-cache-dir", wheel])

    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    help_text = _run([venv / "bin" / "pglab", "--help"], env=env).stdout
    assert "train" in help_text and "eval" in help_text

    script = textwrap.dedent(f"""
        import json, pathlib, sys
        import pglab
        pglab.configure_cpu()
        runs = pglab.train("ppo", "CartPole-v1", out={str(tmp_path / "run")!r}, steps=128,
                           hyperparams="zoo", eval_every=128, eval_episodes=1, quiet=True,
                           config={TINY_PPO!r})
        print(json.dumps({{"file": pglab.__file__, "path": sys.path,
                          "step": runs[0].summary["step"], "config": runs[0].config}}))
    """)
    out = json.loads(_run([python, "-c", script], env=env, cwd=tmp_path).stdout
                     .strip().splitlines()[-1])
    assert Path(out["file"]).resolve().is_relative_to(site.resolve()), out["file"]
    assert str(ROOT / "src") not in out["path"]
    assert out["step"] == 128
    config = out["config"]
    assert config["hyperparams"] == "zoo"
    # The tuned CartPole-v1 settings (gamma 0.98, gae_lambda 0.8) came from the wheel's
    # ppo.yml, under the tiny settings.
    agent = config["agent"]
    assert agent["gamma"] == 0.98 and agent["gae_lambda"] == 0.8 and agent["n_envs"] == 2
