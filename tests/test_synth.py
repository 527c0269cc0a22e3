"""qcar-synth on the paper's data: designs, independent verification, analysis of the paper's gains."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from qcar_model.gainsfile import dumps, load_gains
from synth.cli import main
from synth.document import PAPER_KS

REPO = Path(__file__).resolve().parents[1]
PAPER_KS_FILE = REPO / "qcar_model" / "data" / "paper_Ks.toml"
PAPER_KA_FILE = REPO / "qcar_model" / "data" / "paper_Ka.toml"
GAMMA_COR2 = 5.2922  # our Corollary 2 optimum (phase 1); docs/user-guide.md gives it with the paper's figures


@pytest.fixture(scope="module")
def standard(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("std") / "gains_standard.toml"
    assert main(["design", "--method", "standard", "--dbar", "10ms", "--delay-rate-max", "0.1", "--rho", "1",
                 "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def reliable(theorem2_gains: Path) -> Path:
    return theorem2_gains


def test_corollary2_reproduces_the_papers_Ks(standard: Path) -> None:
    g = load_gains(standard)
    assert g.design.certified and g.design.method == "standard"
    gamma_min = g.raw["design"]["gamma_min"]
    assert gamma_min == pytest.approx(GAMMA_COR2, rel=2e-3)
    assert g.design.gamma is not None and g.design.gamma <= gamma_min * (1 + 1e-3) + 1e-9
    # All four rules get the same gains, as in eq. (37).
    np.testing.assert_allclose(g.gains, np.tile(g.gains[0], (4, 1)), rtol=1e-3)
    rel = np.abs(g.gains[0] - PAPER_KS[0]) / np.abs(PAPER_KS[0])
    print("K_s relative difference to eq. (37):", np.round(rel * 100, 2), "%")
    # Elements 2-4 within 5 %; K_1 lies on a flat optimal face and is within 7 %: within 0.1 % of
    # gamma* it spans -2.1e4 .. -4.6e4 by tie-break (bench/bench_synth_flat.py), eq. (37) has -3.33e4.
    assert np.all(rel[1:] < 0.05) and rel[0] < 0.07


def test_paper_Ks_is_an_optimal_point_of_the_design() -> None:
    from qcar_model import paper_vehicle
    from synth.design import analyse
    from synth.verify import spec_of

    g = load_gains(PAPER_KS_FILE)
    r = analyse(paper_vehicle(), spec_of(g), g.gains, form="design", log=lambda s: None)
    assert r.gamma == pytest.approx(GAMMA_COR2, rel=0.01)
    # Theorem 1 / Corollary 1 skips the Rbar - 2 Pbar step, so it certifies a smaller gamma.
    t1 = analyse(paper_vehicle(), spec_of(g), g.gains, form="theorem1", log=lambda s: None)
    assert 4.5 < t1.gamma < r.gamma


def test_theorem2_beats_the_papers_gamma_and_verifies(reliable: Path) -> None:
    g = load_gains(reliable)
    assert g.design.gamma is not None and g.design.gamma < 28.6991
    assert 12.0 < g.design.gamma < 20.0  # a careful reconstruction reaches the mid-teens
    r = subprocess.run([sys.executable, "-m", "synth.cli", "verify", str(reliable)], capture_output=True, text=True,
                       timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "FAIL" not in r.stdout and r.stdout.count("PASS") == 5
    assert "(22)/(23) Theorem 2" in r.stdout and "(14)-(16) Theorem 1" in r.stdout


def test_verify_needs_no_cvxpy(reliable: Path) -> None:
    code = (
        "import sys; sys.modules['cvxpy'] = None\n"
        "from synth.cli import main\n"
        f"raise SystemExit(main(['verify', {str(reliable)!r}]))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr


def edited(src: Path, dst: Path, edit: object) -> Path:
    data = tomllib.loads(src.read_text())
    edit(data)  # type: ignore[operator]
    dst.write_text(dumps(data))
    return dst


def test_verify_fails_on_a_gain_changed_by_half(reliable: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                ) -> None:
    def bump(d: dict) -> None:  # type: ignore[type-arg]
        d["gains"][1][2] *= 1.5

    bad = edited(reliable, tmp_path / "bad_gain.toml", bump)
    assert main(["verify", str(bad)]) == 1
    err = capsys.readouterr()
    assert "LMI (22)/(23) Theorem 2 design LMIs fails" in err.err
    assert "j=2" in err.err  # the changed rule is named
    assert "content_hash does not match" in err.out


def test_verify_fails_on_an_altered_certificate(reliable: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    def alter(d: dict) -> None:  # type: ignore[type-arg]
        d["certificate"]["P"] = (np.array(d["certificate"]["P"]) * 0.5).tolist()

    bad = edited(reliable, tmp_path / "bad_cert.toml", alter)
    assert main(["verify", str(bad)]) == 1
    assert "fails" in capsys.readouterr().err


def test_verify_of_uncertified_gains_reports_the_closed_loop(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", str(PAPER_KA_FILE), "--json"]) == 0
    out = capsys.readouterr().out
    assert '"certified": false' in out and '"stable_zero_delay": true' in out


@pytest.mark.parametrize("scale", [1e150, 1e300])
def test_verify_of_huge_finite_gains_fails_in_one_line_without_a_traceback(scale: float, tmp_path: Path) -> None:
    from qcar_model.gainsfile import with_hash

    g = load_gains(PAPER_KA_FILE)
    data = {k: v for k, v in g.raw.items() if k not in ("format_version", "content_hash")}
    data["gains"] = [[x * scale for x in row] for row in data["gains"]]  # finite, and overflowing in the sweep
    path = tmp_path / "huge.toml"
    path.write_text(dumps(with_hash(data)))
    r = subprocess.run([sys.executable, "-m", "synth.cli", "verify", str(path)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip() == f"qcar-synth verify: {path}: closed loop unstable at zero delay", r.stderr
    assert "UNSTABLE" in r.stdout and "gamma stated in the file (no certificate)" in r.stdout


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--dbar", "ten"], "--dbar"),
        (["--fault", "0.5:0.1"], "fault range"),
        (["--fault", "a:b"], "--fault"),
        (["--delay-rate-max", "1.5"], "delay_rate_max"),
        (["--vehicle", "/nonexistent/v.toml"], "no such file"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(args: list[str], needle: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "g.toml"
    assert main(["design", "-o", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_output_directory_must_exist(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "-o", str(tmp_path / "no" / "g.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_infeasible_design_names_the_blocking_family(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "g.toml"
    # rho = 1e4 asks x'Px < 1e4 to keep |z2| < 1: the output constraints (24) cannot hold.
    assert main(["design", "--method", "standard", "--rho", "1e4", "--solver", "CVXOPT", "-o", str(out)]) == 1
    err = capsys.readouterr().err
    # neither CVXOPT nor Clarabel certifies infeasibility here: they fail, and that is what is said
    assert "output constraints (24)" in err and "the pair LMIs alone" in err and "blocks the design" in err
    assert not out.exists()


@pytest.mark.parametrize(("status", "needle"), [
    ("solver_error", "no solution (CVXOPT: solver_error); without the output constraints (24): no solution"),
    ("infeasible", "infeasible: the H-infinity pair LMIs (22)/(23) (dbar=10 ms"),
])
def test_a_solver_failure_is_never_reported_as_infeasibility(status: str, needle: str,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    # The diagnosis logic alone: the solver's answer is replaced, the problems are the real ones.
    import synth.design as sd
    from qcar_model.vehicle import paper_vehicle
    from synth.lmis import Spec

    monkeypatch.setattr(sd, "_solve", lambda cp, prob, solver: status)
    with pytest.raises(sd.DesignError) as exc:
        sd.design(paper_vehicle(), Spec(method="standard", dbar=0.01, delay_rate_max=0.1), solver="CVXOPT",
                  log=lambda m: None)
    msg = str(exc.value)
    assert needle in msg, msg
    assert isinstance(exc.value, sd.InfeasibleError) == (status == "infeasible")
    assert ("infeasible" in msg) == (status == "infeasible")


@pytest.mark.parametrize(("argv", "says"), [
    (["design", "--fault", "1.5:2", "-o", "{out}"], "0 < min < max <= 1"),
    (["design", "--fault", "0.5:0.1", "-o", "{out}"], "0 < min < max <= 1"),
    (["design", "--dbar", "0ms", "-o", "{out}"], "dbar must be a positive"),
    (["design", "--delay-rate-max", "1.0", "-o", "{out}"], "delay_rate_max must be in [0, 1)"),
    (["design", "--solver", "NOSUCH", "-o", "{out}"], "--solver: 'NOSUCH' is not installed"),
    (["analyse", "qcar_model/data/paper_Ks.toml", "--solver", "nosuch"], "--solver: 'nosuch' is not installed"),
])
def test_synth_refuses_meaningless_ranges_and_unknown_solvers_with_exit_2(
        argv: list[str], says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "g.toml"
    assert main([a.replace("{out}", str(out)) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not list(tmp_path.iterdir())  # nothing written


def test_mu_is_a_deprecated_alias_of_delay_rate_max(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from synth.cli import UsageError, _delay_rate_max

    assert _delay_rate_max(argparse.Namespace(delay_rate_max=None, mu_deprecated=None)) == 0.1
    assert _delay_rate_max(argparse.Namespace(delay_rate_max=0.3, mu_deprecated=None)) == 0.3
    assert capsys.readouterr().err == ""
    assert _delay_rate_max(argparse.Namespace(delay_rate_max=None, mu_deprecated=0.2)) == 0.2
    assert "--mu is deprecated" in capsys.readouterr().err
    with pytest.raises(UsageError, match="not both"):
        _delay_rate_max(argparse.Namespace(delay_rate_max=0.2, mu_deprecated=0.2))


def test_verify_fails_a_file_whose_mixed_pair_is_unstable(tmp_path: Path) -> None:
    """Each (A_i, K_i) stable, but K_2 with A_1 is not: the loop meets that pair (h taken at t - d), so verify
    must fail it."""
    from qcar_model.gainsfile import with_hash, write_gains
    from qcar_model.vertices import vertices
    from synth.verify import closed_loop

    data = tomllib.loads((REPO / "qcar_model/data/paper_Ks.toml").read_text())  # standard: m_a = 1
    k2 = [-71053.3, 12107.1, -986.0, -1262.8]  # stable with vertex 2 only (found by a random search)
    sky = [0.0, 0.0, -5000.0, 0.0]
    data["gains"] = [sky, k2, sky, sky]
    data.pop("content_hash")
    path = tmp_path / "mixed.toml"
    write_gains(path, with_hash(data))
    g = load_gains(path)
    verts = vertices(g.vehicle)
    matched = [max(np.linalg.eigvals(p.A + p.B @ g.gains[i:i + 1]).real) for i, p in enumerate(verts)]
    assert max(matched) < 0  # the old, matched-only check would pass it
    cl = closed_loop(g, n_freq=50)
    bad = [r for r in cl["eigen"] if r["max_real"] >= 0]
    assert not cl["stable_zero_delay"] and {(r["vertex"], r["gain"]) for r in bad} == {(1, 2), (3, 2), (4, 2)}
    r = subprocess.run([sys.executable, "-m", "synth.cli", "verify", str(path)], capture_output=True, text=True,
                       cwd=REPO)
    assert r.returncode == 1 and "unstable at zero delay" in r.stderr, (r.stdout, r.stderr)


def test_analyse_says_not_certified_when_the_numpy_recheck_of_a_solver_result_fails(
        theorem2_gains: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """A solver result that does not hold (here: the file's own certificate with P scaled past what its LMIs
    allow, reported 'optimal_inaccurate') is refused; the sound one is accepted."""
    import dataclasses
    import json

    import synth.design
    from synth.certificate import Certificate
    from synth.design import SolveResult

    g = load_gains(theorem2_gains)
    good = Certificate.from_dict(g.raw["certificate"])

    def fake(cert: Certificate, status: str) -> object:
        return lambda *a, **k: SolveResult(cert.gamma, cert.gamma, status, "FAKE", 0.1, g.gains, cert, 0.0, {})

    for cert, status, certified in ((good, "optimal", True),
                                    (dataclasses.replace(good, Pbar=-good.Pbar), "optimal_inaccurate", False)):
        monkeypatch.setattr(synth.design, "analyse", fake(cert, status))
        rc = main(["analyse", str(theorem2_gains), "--form", "design", "--json"])
        row = json.loads(capsys.readouterr().out)["certified"]["design"]
        assert (rc == 0) is certified and (row["gamma"] is not None) is certified, row
        if not certified:
            err = row["error"]
            assert "not certified" in err and "optimal_inaccurate" in err and "positivity" in err, err


def test_design_says_when_the_rule_gains_came_out_equal() -> None:
    from synth.cli import equal_rules_note

    assert "equal" in (equal_rules_note(np.tile([1e4, -2e4, 3e3, 1e2], (4, 1))) or "")
    ka = load_gains(REPO / "qcar_model/data/paper_Ka.toml").gains  # rows differ by up to 3 %
    assert equal_rules_note(ka) is None


def test_sweep_gives_gamma_at_one_point_and_the_delay_margins_of_a_file(tmp_path: Path) -> None:
    import json

    r = subprocess.run([sys.executable, "-m", "synth.cli", "sweep", "--dbar", "10ms", "--fault", "0.1:0.5", "--json",
                        "--workers", "1", "--out", str(tmp_path / "sw"),
                        "--margins", str(REPO / "qcar_model/data/paper_Ka.toml")],
                       capture_output=True, text=True, cwd=REPO, timeout=600)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    # Theorem 2 on the paper's data: gamma = 16.12 (docs/user-guide.md); the ride better than passive either way
    (pt,) = out["points"]
    assert pt["gamma"] == pytest.approx(16.12, rel=0.01) and pt["dbar_ms"] == 10.0
    assert 0 < pt["rms_healthy"] < 1 and 0 < pt["rms_faulty"] < 1 and set(pt["margins_ms"]) == {"0.1", "0.5", "1"}
    assert (tmp_path / "sw" / "points.csv").is_file()
    margins = {x["m_a"]: x["delay_margin_ms"] for x in out["margins"]["rows"]}
    assert set(margins) == {0.1, 0.5, 1.0} and margins[1.0] < margins[0.5] < margins[0.1]
    assert margins[0.5] > 10.0  # K_a is certified (by the paper) for d <= 10 ms over m_a in [0.1, 0.5]
