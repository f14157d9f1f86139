"""tests/run_suite.py, the net behind `make test`: a crashed worker is shown on stderr and
counted in the last line, its tests run again, and nothing else is retried. Fast: pytest
itself is replaced by a stub that writes the JUnit files of made-up rounds."""

from __future__ import annotations

import run_suite

CRASHED = "worker 'gw{w}' crashed while running '{test}'"


def junit(path, crashed=(), failed=0, passed=1):
    cases = [f'<testcase name="ok{i}"/>' for i in range(passed)]
    cases += [f'<testcase name="c{i}"><failure message="{CRASHED.format(w=i, test=t)}"/></testcase>'
              for i, t in enumerate(crashed)]
    cases += [f'<testcase name="f{i}"><failure message="assert 1 == 2"/></testcase>' for i in range(failed)]
    with open(path, "w") as f:
        f.write(f"<testsuites><testsuite>{''.join(cases)}</testsuite></testsuites>")


def stub(monkeypatch, rounds):
    """pytest replaced: round r writes ``rounds[r]`` (junit keywords) and returns its status."""
    calls = []

    def fake(args, path, env=None):
        kw = rounds[len(calls)]
        calls.append(args)
        junit(path, **kw)
        return 1 if kw.get("crashed") or kw.get("failed") else 0

    monkeypatch.setattr(run_suite, "pytest", fake)
    return calls


def test_outcome_names_crashed_tests_and_counts_workers(tmp_path):
    path = tmp_path / "r.xml"
    junit(path, crashed=("tests/test_a.py::test_x", "tests/test_b.py::test_y"), failed=1)
    assert run_suite.outcome(str(path)) == (["tests/test_a.py::test_x", "tests/test_b.py::test_y"], 2, 1)


def test_a_crash_is_loud_counted_and_rerun(monkeypatch, capsys):
    calls = stub(monkeypatch, [{"crashed": ("tests/test_a.py::test_x",)}, {}])
    assert run_suite.main(["-q"]) == 0
    out, err = capsys.readouterr()
    assert "CRASHED: 1 xdist worker(s) died in round 0" in err and "tests/test_a.py::test_x" in err
    assert out.rstrip().splitlines()[-1] == "run_suite: 1 crashed worker"
    assert calls[1][-1] == "tests/test_a.py::test_x"


def test_a_clean_run_says_zero(monkeypatch, capsys):
    stub(monkeypatch, [{}])
    assert run_suite.main([]) == 0
    out, err = capsys.readouterr()
    assert out.rstrip().splitlines()[-1] == "run_suite: 0 crashed workers" and "CRASHED" not in err


def test_failures_are_not_retried_and_crashes_of_every_round_count(monkeypatch, capsys):
    calls = stub(monkeypatch, [{"crashed": ("t::a",), "failed": 1}])
    assert run_suite.main([]) == 1 and len(calls) == 1
    calls = stub(monkeypatch, [{"crashed": ("t::a",)}, {"crashed": ("t::a",)}, {"crashed": ("t::a",)}])
    assert run_suite.main([]) == 1 and len(calls) == 1 + run_suite.ROUNDS
    assert capsys.readouterr().out.rstrip().splitlines()[-1] == "run_suite: 3 crashed workers"
