"""`tar-gcs serve` logs the GCS's own events on stderr at the level $TAR_GCS_LOG_LEVEL asks for."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest

from server.commands.serve import _log_events


@pytest.fixture
def server_log() -> Iterator[logging.Logger]:
    log = logging.getLogger("server")
    saved = (log.level, list(log.handlers), log.propagate)
    yield log
    log.setLevel(saved[0])
    log.handlers[:] = saved[1]
    log.propagate = saved[2]


@pytest.mark.parametrize(
    ("env", "level"), [(None, logging.INFO), ("debug", logging.DEBUG), ("loud", logging.INFO)]
)
def test_log_level_from_the_environment(
    server_log: logging.Logger,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    env,
    level,
) -> None:
    if env is None:
        monkeypatch.delenv("TAR_GCS_LOG_LEVEL", raising=False)
    else:
        monkeypatch.setenv("TAR_GCS_LOG_LEVEL", env)
    _log_events()
    assert server_log.level == level
    logging.getLogger("server.pipeline.session").info(
        "tracker lost the target at frame 7: csrt reported failure"
    )
    err = capsys.readouterr().err
    assert "INFO server.pipeline.session: tracker lost the target at frame 7" in err
    assert ("is not DEBUG, INFO, WARNING or ERROR: using INFO" in err) == (env == "loud")
