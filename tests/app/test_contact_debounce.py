"""The contact flag turns on after ``estimator.contact_debounce_s`` and off after its own
``estimator.contact_release_debounce_s`` (issue 12: a short on-debounce for a 50 ms contact
latency; a release as long as before, so a dip inside a perch does not end the contact)."""

from __future__ import annotations

from pathlib import Path

from payload_app.cmd_demo import DEMO_CONFIG
from payload_app.config import Config, parse_config
from payload_app.config_sections import EstimatorConfig
from payload_app.runtime import PayloadService


def _config(tmp_path: Path, **estimator: float) -> Config:
    data = {k: dict(v) for k, v in DEMO_CONFIG.items()}
    data["log"]["directory"] = str(tmp_path)
    data["estimator"] = {**data.get("estimator", {}), **estimator}
    return parse_config(data)


def test_on_and_off_debounce_come_from_their_own_keys(tmp_path: Path) -> None:
    cfg = _config(tmp_path, contact_debounce_s=0.02, contact_release_debounce_s=0.3)
    contact = PayloadService(cfg, connection="udpout:127.0.0.1:9").contact  # built, not started
    on, off = cfg.estimator.contact_threshold_n, cfg.estimator.release_threshold_n
    t = 0.0
    for _ in range(3):  # 20 ms over the threshold at 100 Hz
        contact.update_value(t, on + 0.1, True)
        t += 0.01
    assert contact.in_contact
    for _ in range(20):  # 0.2 s below the release threshold: not yet released
        contact.update_value(t, off - 0.05, True)
        t += 0.01
    assert contact.in_contact
    for _ in range(12):
        contact.update_value(t, off - 0.05, True)
        t += 0.01
    assert not contact.in_contact


def test_a_config_that_sets_only_the_on_debounce_keeps_the_default_release(
        tmp_path: Path) -> None:
    cfg = _config(tmp_path, contact_debounce_s=0.05)
    contact = PayloadService(cfg, connection="udpout:127.0.0.1:9").contact
    assert contact.debounce_on_s == 0.05
    assert contact.debounce_off_s == EstimatorConfig().contact_release_debounce_s == 0.15


def test_the_confident_path_comes_from_its_keys_and_is_on_by_default(tmp_path: Path) -> None:
    contact = PayloadService(_config(tmp_path), connection="udpout:127.0.0.1:9").contact
    defaults = EstimatorConfig()
    assert (contact.fast_sigma, contact.fast_debounce_s) == (
        defaults.contact_fast_sigma, defaults.contact_fast_debounce_s) == (4.0, 0.01)
    cfg = _config(tmp_path, contact_fast_sigma=0.0)
    off = PayloadService(cfg, connection="udpout:127.0.0.1:9").contact
    assert off.fast_sigma == 0.0
    on = cfg.estimator.contact_threshold_n
    for i in range(5):  # confident, but the confident path is off: the slow debounce holds
        off.update_value(i * 0.01, on + 0.5, True, fast_n=on + 0.5, fast_sigma_n=1e-3)
    assert not off.in_contact
