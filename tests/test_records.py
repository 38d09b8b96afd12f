"""Typed verification records (issue 24): what the engine found is records with the keys
results.json had, written and read back exactly; one description (findings.describe) is
what the terminal and the HTML report both show, in the engine's own words of strength;
and the results format documents every key."""
from __future__ import annotations

import dataclasses
import html
import json
import re

import pytest
from shipped import ROOT, SCENARIOS

from cladp_verify import findings, records, results
from cladp_verify.cli import _print_verification, main

RECORDS = [c for c in vars(findings).values() if dataclasses.is_dataclass(c) and c.__module__ == findings.__name__
           and c not in (findings.Row, findings.Section)]
PARTS = {"rank_conditions": findings.RankConditions, "chi": findings.ChiSummary, "constants": findings.Constants,
         "varthetas": findings.Varthetas, "gain_conditions": findings.GainConditions, "observed_Z": findings.ObservedZ,
         "decay_rate": findings.DecayRate, "attainability": findings.Attainability,
         "region_of_attraction": findings.RegionOfAttraction, "optimality": findings.Optimality}


def test_the_results_format_documents_every_key_of_every_record():
    page = (ROOT / "docs" / "results-format.md").read_text()
    section = page[page.index("## Verification"):]
    for rec in RECORDS:
        assert f"`{rec.__name__}`" in section or f"### {rec.__name__}" in section, rec.__name__
        for f in dataclasses.fields(rec):
            assert f"`{f.name}`" in section, f"{rec.__name__}.{f.name} is not in docs/results-format.md"


def test_optional_keys_are_left_out_while_none_and_the_engine_refuses_unknown_keys():
    chi = findings.ChiSummary(kind="ball", radius=2.0, samples=3)
    assert records.to_json(chi) == {"kind": "ball", "radius": 2.0, "samples": 3, "contains_trajectory": False,
                                    "contains_points": False, "contains_Z_bar_ball": False, "large_enough": False}
    assert records.from_json(findings.ChiSummary, records.to_json(chi)) == chi
    assert records.from_json(findings.ChiSummary, {"kind": "ball", "later_key": 1}).kind == "ball"   # a newer file
    with pytest.raises(KeyError, match="later_key"):
        records.from_json(findings.ChiSummary, {"kind": "ball", "later_key": 1}, strict=True)


def test_a_skipped_verification_is_described_by_its_reason_only(capsys):
    v = findings.Verification(skipped="the run did not complete")
    assert findings.describe(v) == [] and findings.describe(None) == []
    _print_verification(v)
    assert capsys.readouterr().out == "verification skipped: the run did not complete\n"


@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    out = tmp_path_factory.mktemp("records") / "v"
    import contextlib
    import io
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert main(["verify", str(SCENARIOS / "first_order_conditions.toml"), "--out", str(out)]) == 0
    return out, text.getvalue()


def _strings_under(d, key: str) -> set[str]:
    if isinstance(d, dict):
        return {v for k, v in d.items() if k == key and isinstance(v, str)} | set().union(
            *(_strings_under(v, key) for v in d.values()))
    if isinstance(d, list):
        return set().union(*(_strings_under(v, key) for v in d)) if d else set()
    return set()


def test_results_json_loads_as_the_records_and_writes_back_byte_for_byte(verified):
    out, _ = verified
    saved = json.loads((out / "results.json").read_text())["verification"]
    back = results.load(out).verification
    assert isinstance(back, findings.Verification)
    for name, rec in PARTS.items():
        assert isinstance(getattr(back, name), rec), name
    assert all(isinstance(m, findings.Margin) for m in back.gain_conditions.margins.values())
    assert all(isinstance(k, findings.ConstantKind) for k in back.constants.kinds.values())
    assert isinstance(back.decay_rate.learned, findings.LMICertificate)
    assert isinstance(back.region_of_attraction.certificate, findings.RegionCertificate)
    assert json.dumps(records.to_json(back)) == json.dumps(saved)        # no key lost, added or reordered


def test_the_terminal_and_the_report_show_the_same_rows_in_the_engines_words(verified):
    out, text = verified
    res = results.load(out)
    page = html.unescape(re.sub(r"<[^>]+>", " ", (out / "report.html").read_text()))
    sections = findings.describe(res.verification)
    assert [s.id for s in sections] == ["verification-chi", "verification-rank", "verification-conditions",
                                        "verification-constants", "verification-certificates"]
    saved = json.loads((out / "results.json").read_text())["verification"]
    stored = _strings_under(saved, "kind") | set(saved["varthetas"]["kinds"].values())
    for s in sections:
        assert f'id="{s.id}"' in (out / "report.html").read_text()
        for r in s.rows:
            for part in (r.label, r.value, r.note):
                assert part in text and part in page, (s.id, part)
            if r.kind == "certified":       # the one word not stored as a kind: the certificate says so itself
                assert res.verification.region_of_attraction.certificate.certified
            else:
                assert r.kind in stored | {""}, (r.label, r.kind)
    assert {"proven", "computed", "estimated"} <= {r.kind for s in sections for r in s.rows}
