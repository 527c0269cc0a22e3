"""The one field validator the five file formats share: one line naming the file and field."""

from __future__ import annotations

import re

import pytest

from controller.config import load_config_file
from controller.core import ConfigError
from qcar_model.gainsfile import GainsFileError, parse_gains
from qcar_model.vehicle import VehicleFileError, vehicle_from_tables
from qcar_rt.fields import FieldError, Fields
from synth.certificate import Certificate, CertificateError


def test_numbers_types_ranges_and_unknown_fields_name_the_file_and_the_dotted_field() -> None:
    f = Fields({"a": 1.5, "b": True, "c": "x", "n": [1, 2], "t": {"k": -1}}, "top", "f.toml")
    assert f.num("a", lo=0, hi=2) == 1.5 and f.num("zz", 3.0) == 3.0 and f.opt("zz") is None
    cases = [
        (lambda: f.num("missing"), "f.toml: top.missing: missing"),
        (lambda: f.num("b"), "f.toml: top.b: must be a finite number, got True"),
        (lambda: f.num("a", hi=1), "f.toml: top.a: must be <= 1, got 1.5"),
        (lambda: f.num("a", below=1.5), "f.toml: top.a: must be < 1.5, got 1.5"),
        (lambda: f.table("t").num("k", positive=True), "f.toml: top.t.k: must be > 0, got -1"),
        (lambda: f.table("c"), "f.toml: [top.c]: missing table"),
        (lambda: f.str_("c", choices=("y",)), "f.toml: top.c: must be one of y, got 'x'"),
        (lambda: f.flag("a"), "f.toml: top.a: must be true or false, got 1.5"),
        (lambda: f.nums("n", length=3), "f.toml: top.n: must be 3 numbers"),
        (lambda: f.typed("b", (int,)), "f.toml: top.b: expected int, got True"),
        (lambda: f.unknown({"a", "b", "c", "n"}), "f.toml: top.t: unknown field"),
    ]
    for call, text in cases:
        with pytest.raises(FieldError) as exc:
            call()
        assert str(exc.value).startswith(text), (str(exc.value), text)
        assert "\n" not in str(exc.value)


def test_each_format_raises_its_own_error_through_the_helper(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(VehicleFileError, match=r"^v\.toml: vehicle\.ks: must be in \(0, 10000000\] N/m, got -1$"):
        vehicle_from_tables({"vehicle": {"ks": -1}, "premise": {}}, "v.toml")
    with pytest.raises(VehicleFileError, match=r"^v\.toml: \[premise\]: missing table$"):
        vehicle_from_tables({"vehicle": {}}, "v.toml")
    with pytest.raises(GainsFileError, match=r"^g\.toml: \[design\]: missing table$"):
        parse_gains({"format_version": 2, "gains": [[0.0] * 4] * 4}, "g.toml")
    with pytest.raises(CertificateError, match=r"^certificate\.kind: missing$"):
        Certificate.from_dict({})
    cfg = tmp_path / "c.toml"
    cfg.write_text("[ctrl]\nrate = nan\n")
    with pytest.raises(ConfigError, match=r"c\.toml: ctrl\.rate: must be finite$"):
        load_config_file(cfg)


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("delay_rate_max", 1.0, "design.delay_rate_max: must be in [0, 1)"),
    ("delay_rate_max", -0.1, "design.delay_rate_max: must be in [0, 1)"),
    ("fault_max", 1.5, "design.fault_max: must be in [0, 1]"),
    ("fault_min", -0.5, "design.fault_min: must be in [0, 1]"),
    ("dbar_s", 5.0, "design.dbar_s: must be in (0, 1] s"),
    ("variant", "turbo", "design.variant: must be one of"),
])
def test_a_gains_file_s_design_fields_have_enforced_ranges(field: str, value: object, needle: str) -> None:
    from qcar_model.gainsfile import canonical_hash, load_gains

    g = load_gains("qcar_model/data/paper_Ka.toml")
    data = {**g.raw, "design": {**g.raw["design"], field: value}}
    data["content_hash"] = canonical_hash(data)
    with pytest.raises(GainsFileError, match=re.escape(needle)):
        parse_gains(data, "x.toml")
