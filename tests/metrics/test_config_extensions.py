"""Extension settings (map terms, named variants) leave the paper's settings and hash alone."""

import dataclasses

from metrics import config as cfgmod
from metrics.config import ProtocolConfig


def test_paper_settings_list_every_non_extension_field():
    names = {f.name for f in dataclasses.fields(ProtocolConfig)}
    d = ProtocolConfig().as_dict()
    assert set(d) == names - cfgmod.EXTENSION_SETTINGS


def test_an_extension_setting_enters_the_hash_only_when_changed(monkeypatch):
    base = ProtocolConfig()
    monkeypatch.setattr(cfgmod, "EXTENSION_SETTINGS", frozenset({"kd"}))
    monkeypatch.setattr(cfgmod, "_HASHES", {})
    assert "kd" not in base.as_dict()
    changed = base.replace(kd=0.5)
    assert changed.as_dict()["kd"] == 0.5
    assert changed.hash() != base.hash()
