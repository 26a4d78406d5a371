"""Parameter values a GCS set are persisted (``mavlink.param_file``) and win over the config at
the next start (README, Parameters). They used to reach only the parameter store, so after a
restart a GCS read back PERCH_TIMEOUT 45 s while the perch still gave up after the config's
30 s. Now the service starts from the config with those values in place."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from mavlink_bridge.params import ParamStore
from payload_app.cmd_demo import DEMO_CONFIG
from payload_app.config import PARAM_TABLE, Config, parse_config
from payload_app.runtime import PayloadService, config_values_for_params, with_persisted_params


def _config(tmp_path: Path, param_file: str = "params.json") -> Config:
    data = {k: dict(v) for k, v in DEMO_CONFIG.items()}
    data["log"]["directory"] = str(tmp_path)
    data["mavlink"]["param_file"] = str(tmp_path / param_file) if param_file else ""
    return parse_config(data)


def _persist(cfg: Config, tmp_path: Path, **values: float) -> None:
    """What a GCS's PARAM_SETs to the service leave in its file."""
    store = ParamStore(PARAM_TABLE, path=tmp_path / "params.json",
                       config_values=config_values_for_params(cfg))
    for name, value in values.items():
        store.set(name, value)


def test_persisted_values_win_over_the_config(tmp_path: Path) -> None:
    cfg = _config(tmp_path)
    _persist(cfg, tmp_path, PERCH_TIMEOUT=45.0, EST_KIND=1.0, PERCH_APPR_TH=25.0)
    out = with_persisted_params(cfg)
    assert out.perch.timeout_s == 45.0
    assert out.estimator.kind == "directional"
    assert out.perch.approach_theta_deg == 25.0
    assert out.perch.contact_threshold_n == cfg.perch.contact_threshold_n  # not persisted
    service = PayloadService(cfg, connection="udpout:127.0.0.1:9")  # built, not started
    assert service.cfg == out
    assert service.perch.settings.approach_timeout_s == 45.0


def test_without_a_param_file_the_config_stands(tmp_path: Path) -> None:
    cfg = _config(tmp_path)
    assert with_persisted_params(cfg) is cfg  # the file does not exist yet
    assert with_persisted_params(_config(tmp_path, param_file="")) == _config(
        tmp_path, param_file="")


def test_values_the_config_rules_refuse_leave_the_config_with_a_warning(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cfg = _config(tmp_path)
    # each in its range, but the perch threshold above the failsafe's force limit (3 N)
    _persist(cfg, tmp_path, PERCH_CONT_THR=5.0)
    with caplog.at_level(logging.WARNING, logger="payload_app.runtime"):
        out = with_persisted_params(cfg)
    assert out is cfg
    assert any("persisted parameters are not applied" in r.getMessage()
               and "force_limit_n" in r.getMessage() for r in caplog.records), caplog.text
