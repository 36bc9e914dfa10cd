"""The named protocol variants (metrics/variants.py, docs/protocol.md#13-protocol-variants)."""

import re
from pathlib import Path

import pytest

from metrics import variants
from metrics.config import DEFAULT, EXTENSION_SETTINGS

DOCS = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()


def _anchors(md: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    out = set()
    for h in re.findall(r"^#+ (.+)$", md, flags=re.M):
        out.add(re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-"))
    return out


@pytest.mark.parametrize("v", variants.VARIANTS, ids=lambda v: v.name)
def test_every_variant_builds_a_valid_config_with_its_own_hash(v):
    if variants.missing_settings(v):  # its settings come with another branch (the LQR, comfort)
        pytest.skip(f"ProtocolConfig has no {', '.join(variants.missing_settings(v))}")
    cfg = variants.apply(DEFAULT, [v.name])
    assert cfg.hash() != DEFAULT.hash()
    assert variants.matching(cfg) == [v.name]
    for k in v.changes:
        assert k in cfg.as_dict()  # changed extension settings enter the hash
    assert v.anchor in _anchors(DOCS), v.docs


def test_variants_are_one_at_a_time_and_distinct():
    names = [v.name for v in variants.VARIANTS]
    assert len(set(names)) == len(names)
    assert all(len(v.changes) == 1 for v in variants.VARIANTS)
    assert {"stopped_ego_not_at_fault", "ep_min_recorded_motion_m"} <= EXTENSION_SETTINGS


def test_paper_protocol_matches_no_variant():
    assert variants.matching(DEFAULT) == []


def test_combining_and_conflicts():
    cfg = variants.apply(DEFAULT, ["ep-moving-only", "stopped-ego-not-at-fault"])
    assert cfg.ep_min_recorded_motion_m == 2.0 and cfg.stopped_ego_not_at_fault
    assert variants.matching(cfg) == ["stopped-ego-not-at-fault", "ep-moving-only"]
    with pytest.raises(ValueError, match="command line sets it to 'first_pose'"):
        variants.combined_changes(["ep-from-origin"], {"ep_start": "first_pose"})
    assert variants.combined_changes(["ep-from-origin"], {"ep_start": "origin"}) == \
        {"ep_start": "origin"}
    with pytest.raises(ValueError, match="unknown protocol variant 'nope'"):
        variants.get("nope")
