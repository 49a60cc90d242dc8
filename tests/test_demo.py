"""`pglab demo` end to end: every section's plot, table and report entry, within its budget."""

import json

import pytest

from pglab.demo import SECTIONS, Demo, main


@pytest.mark.slow
def test_demo_writes_every_section(tmp_path):
    assert main(Demo(out=tmp_path, quiet=True)) == 0
    report = (tmp_path / "report.md").read_text()
    timings = json.loads((tmp_path / "timings.json").read_text())
    assert len(timings) == len(SECTIONS)
    # The budget of `make demo` (README: about four minutes on two cores); here the sections
    # run on the one CPU this test worker is pinned to.
    assert sum(timings.values()) < 300, timings
    for stem in timings:
        assert (tmp_path / f"{stem}.png").stat().st_size > 20_000, stem
        assert len((tmp_path / f"{stem}.csv").read_text().splitlines()) >= 3, stem
        assert f"]({stem}.png)" in report
