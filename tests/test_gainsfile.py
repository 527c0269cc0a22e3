"""Gains files: the reader refuses bad files naming the field; the paper's files are as generated."""

from __future__ import annotations

import json
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from qcar_model.gainsfile import GainsFileError, dumps, load_gains, parse_gains, with_hash, write_gains
from synth.document import PAPER_KA, PAPER_KS, paper_document

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "qcar_model" / "data"


def test_paper_files_match_generator_and_load() -> None:
    sys.path.insert(0, str(REPO / "tools"))
    try:
        import gen_paper_gains
    finally:
        sys.path.pop(0)
    for name, method in gen_paper_gains.FILES.items():
        assert (DATA / name).read_text() == gen_paper_gains.render(method)
    ks = load_gains(DATA / "paper_Ks.toml")
    ka = load_gains(DATA / "paper_Ka.toml")
    np.testing.assert_array_equal(ks.gains, PAPER_KS)
    np.testing.assert_array_equal(ka.gains, PAPER_KA)
    assert ks.gains[0, 0] == -33260.0 and ka.gains[3, 0] == 42149.0
    assert not ks.design.certified and ka.design.gamma == 28.6991
    assert ka.design.method == "reliable" and (ka.design.fault_min, ka.design.fault_max) == (0.1, 0.5)


def doc() -> dict[str, Any]:
    return with_hash(paper_document("reliable"))


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.update(format_version=3), "format_version"),
        (lambda d: d.pop("gains"), "gains"),
        (lambda d: d.update(gains=[[1.0, 2.0, 3.0]] * 4), "gains"),
        (lambda d: d.update(gains=[[1.0] * 4] * 3), "gains"),
        (lambda d: d["gains"][2].__setitem__(1, float("nan")), r"gains\[2\]\[1\]"),
        (lambda d: d["gains"][0].__setitem__(3, float("inf")), r"gains\[0\]\[3\]"),
        (lambda d: d["gains"][0].__setitem__(0, "x"), r"gains\[0\]\[0\]"),
        (lambda d: d["design"].update(method="magic"), "design.method"),
        (lambda d: d["design"].pop("dbar_s"), "design.dbar_s"),
        (lambda d: d["design"].update(dbar_s=-1.0), "design.dbar_s"),
        (lambda d: d["design"].update(certified="yes"), "design.certified"),
        (lambda d: d["premise"].update(ms_min=2000.0), "ms_min"),
        (lambda d: d.pop("vehicle"), "vehicle"),
    ],
)
def test_bad_files_are_refused_naming_the_field(mutate: Any, field: str) -> None:
    d = doc()
    mutate(d)
    gains = d.pop("gains", None)
    text = dumps(d)
    if gains is not None:  # written by hand: TOML can carry nan/inf, the emitter refuses them
        text = "gains = " + repr(gains).replace("'", '"') + "\n" + text
    with pytest.raises(GainsFileError, match=field):
        parse_gains(tomllib.loads(text), "g.toml", check_hash=False)


def test_hash_mismatch_is_refused_unless_asked(tmp_path: Path) -> None:
    p = tmp_path / "g.toml"
    write_gains(p, paper_document("standard"))
    g = load_gains(p)
    assert g.hash_ok and g.hash32 == int(g.content_hash[7:15], 16)
    p.write_text(p.read_text().replace("-33260.0", "-33261.0", 1))
    with pytest.raises(GainsFileError, match="content_hash"):
        load_gains(p)
    assert not load_gains(p, check_hash=False).hash_ok


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(GainsFileError, match="no such file"):
        load_gains(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("gains = [[1, 2")
    with pytest.raises(GainsFileError, match="not valid TOML"):
        load_gains(tmp_path / "bad.toml")


def test_a_version_1_file_with_mu_is_still_read_and_version_2_names_the_delay_rate_bound(tmp_path: Path) -> None:
    from qcar_model.gainsfile import FORMAT_VERSION, canonical_hash

    g2 = load_gains(DATA / "paper_Ka.toml")
    assert FORMAT_VERSION == 2 and g2.raw["format_version"] == 2 and "delay_rate_max" in g2.raw["design"]
    v1 = json.loads(json.dumps(g2.raw))
    v1["format_version"] = 1
    v1["design"]["mu"] = v1["design"].pop("delay_rate_max")
    v1["content_hash"] = canonical_hash(v1)
    p = tmp_path / "v1.toml"
    p.write_text(dumps(v1))
    g1 = load_gains(p)
    assert g1.design.delay_rate_max == g2.design.delay_rate_max == 0.1
    assert g1.content_hash == v1["content_hash"]  # the old file keeps its own hash
    v1["design"]["delay_rate_max"] = v1["design"].pop("mu")  # version 1 with the new key: the old key is missing
    v1["content_hash"] = canonical_hash(v1)
    p.write_text(dumps(v1))
    with pytest.raises(GainsFileError, match=r"design\.mu: missing"):
        load_gains(p)
