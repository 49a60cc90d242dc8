"""Checkpoint directories: sealed with a manifest, verified before a resume, never deleted
or replaced while readers would take them as complete, and a resume that falls back past
damaged ones."""

import errno
import json

import numpy as np
import pytest

from pglab import faults
from pglab.io import atomic_write
from pglab.training.checkpoint import (CheckpointError, list_checkpoints, prune_checkpoints,
                                       resume_steps, verify_checkpoint, write_checkpoint)


@pytest.fixture
def no_faults():
    yield
    faults.install([])


def files(tag):
    return {"agent.npz": lambda p: atomic_write(p, _npz(a=np.arange(5) + tag)),
            "loop.json": lambda p: atomic_write(p, json.dumps({"tag": tag}))}


def _npz(**arrays):
    import io
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def tag_of(path):
    return json.loads((path / "loop.json").read_text())["tag"]


def test_a_checkpoint_lists_its_files_and_verification_catches_damage(tmp_path):
    path = write_checkpoint(tmp_path, 100, files(1))
    manifest = json.loads((path / "COMPLETE").read_text())
    assert sorted(manifest["files"]) == ["agent.npz", "loop.json"] and manifest["step"] == 100
    verify_checkpoint(path)
    data = (path / "agent.npz").read_bytes()
    (path / "agent.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"agent\.npz: damaged"):
        verify_checkpoint(path)
    (path / "agent.npz").unlink()
    with pytest.raises(CheckpointError, match=r"agent\.npz: missing"):
        verify_checkpoint(path)


def test_checkpoints_from_before_manifests_are_checked_for_readable_files(tmp_path):
    path = write_checkpoint(tmp_path, 100, files(1))
    (path / "COMPLETE").write_text("ok\n")
    verify_checkpoint(path)
    (path / "agent.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(CheckpointError, match=r"agent\.npz: unreadable"):
        verify_checkpoint(path)


def test_replacing_a_checkpoint_moves_the_old_one_aside_first(tmp_path, no_faults):
    write_checkpoint(tmp_path, 100, files(1))
    # A failure between moving the old one aside and renaming the new one in: the old one
    # comes back, whole.
    faults.install([faults.Rule("checkpoint.aside", action="eacces")])
    with pytest.raises(PermissionError):
        write_checkpoint(tmp_path, 100, files(2))
    [(step, path)] = list_checkpoints(tmp_path)
    verify_checkpoint(path)
    assert tag_of(path) == 1 and sorted(p.name for p in tmp_path.iterdir()) == ["step_000000100"]
    faults.install([])
    write_checkpoint(tmp_path, 100, files(2))
    [(_, path)] = list_checkpoints(tmp_path)
    assert tag_of(path) == 2 and sorted(p.name for p in tmp_path.iterdir()) == ["step_000000100"]


def test_pruning_hides_a_checkpoint_before_deleting_it(tmp_path, no_faults):
    for step in (100, 200, 300):
        write_checkpoint(tmp_path, step, files(step))
    # Stopped after the first file of step 100 is deleted: what is left is hidden.
    faults.install([faults.Rule("prune.deleting", action="enospc")])
    with pytest.raises(OSError) as e:
        prune_checkpoints(tmp_path, keep=2)
    assert e.value.errno == errno.ENOSPC and ".step_000000100." in e.value.filename
    assert [s for s, _ in list_checkpoints(tmp_path)] == [200, 300]
    assert any(p.name.startswith(".step_000000100.") for p in tmp_path.iterdir())
    faults.install([])
    prune_checkpoints(tmp_path, keep=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_000000200", "step_000000300"]


def test_a_failed_write_leaves_no_checkpoint_and_no_temporary(tmp_path, no_faults):
    write_checkpoint(tmp_path, 100, files(1))
    faults.install([faults.Rule("checkpoint.file", n=2, action="enospc")])
    with pytest.raises(OSError, match="No space left"):
        write_checkpoint(tmp_path, 200, files(2))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_000000100"]


def test_resume_falls_back_past_damaged_checkpoints_with_a_warning(tmp_path, capsys):
    root = tmp_path / "run" / "checkpoints"
    for step in (100, 200):
        write_checkpoint(root, step, files(step))
    assert resume_steps([root]) == [200]
    (root / "step_000000200" / "loop.json").write_text("{}")
    assert resume_steps([root]) == [100]
    err = " ".join(capsys.readouterr().err.split())
    assert "step_000000200/loop.json: damaged" in err and "trying the one at step 100" in err
    (root / "step_000000100" / "agent.npz").unlink()
    assert resume_steps([root]) == [0]
    assert "starting the run from step 0" in capsys.readouterr().err
    assert resume_steps([tmp_path / "nothing"]) == [0]


def test_lanes_one_checkpoint_apart_resume_together(tmp_path, capsys):
    """A batch killed between its lanes' checkpoints goes back to the oldest lane's step; lanes
    further apart resume on their own."""
    a, b = tmp_path / "a", tmp_path / "b"
    for step in (100, 200):
        write_checkpoint(a, step, files(step))
    write_checkpoint(b, 100, files(100))
    assert resume_steps([a, b]) == [100, 100]
    assert resume_steps([a, tmp_path / "none"]) == [200, 0]   # two checkpoints ahead
    c = tmp_path / "c"
    write_checkpoint(c, 100, files(100))
    assert resume_steps([c, tmp_path / "none"]) == [0, 0]
    write_checkpoint(b, 200, files(200))
    (b / "step_000000200" / "agent.npz").unlink()             # b's newest is damaged
    assert resume_steps([a, b]) == [100, 100]
    assert capsys.readouterr().err.count("warning") == 1


def test_a_resume_tidies_what_a_kill_before_the_prune_left(tmp_path):
    from pglab.training.checkpoint import tidy_checkpoints

    for step in (100, 200, 300):
        write_checkpoint(tmp_path, step, files(step))
    (tmp_path / ".step_000000050.ab12cd34.deleting").mkdir()
    tidy_checkpoints(tmp_path, 300, keep=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_000000200", "step_000000300"]
    # Resuming from an older one (the newest did not verify): nothing visible is removed.
    write_checkpoint(tmp_path, 400, files(400))
    (tmp_path / ".step_000000050.ab12cd34.deleting").mkdir()
    tidy_checkpoints(tmp_path, 200, keep=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "step_000000200", "step_000000300", "step_000000400"]
