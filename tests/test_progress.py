"""The training progress bar: throttled per-step updates, and the last step always drawn."""

import rich.progress

from pglab.progress import training_progress


def test_per_step_updates_are_throttled_and_the_last_is_drawn(monkeypatch):
    seen = []
    real = rich.progress.Progress.update

    def update(self, task, **kw):
        seen.append(kw.get("completed"))
        return real(self, task, **kw)

    monkeypatch.setattr(rich.progress.Progress, "update", update)
    with training_progress("run", total=2000, quiet=False) as progress:
        for step in range(1, 2001):
            progress(step, eval="1.0")
    assert seen[-1] == 2000
    assert len(seen) < 1000  # far fewer draws than steps (10 per second at most)


def test_quiet_draws_nothing(monkeypatch, capsys):
    with training_progress("run", total=10, quiet=True) as progress:
        for step in range(10):
            progress(step)
    assert capsys.readouterr().err == ""
