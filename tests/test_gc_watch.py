"""server.gc_watch: a collection at least warn_ms long is said in the log, rate-limited."""

from __future__ import annotations

import gc
import logging

import pytest

from server import gc_watch


@pytest.fixture
def watch():
    gc_watch.uninstall()
    yield gc_watch
    gc_watch.uninstall()


def test_a_collection_longer_than_the_limit_is_logged_once_per_interval(watch, caplog) -> None:
    watch.install(warn_ms=0.0, every_s=3600.0)  # every collection counts; one line an hour
    with caplog.at_level(logging.WARNING, logger="server.gc_watch"):
        gc.collect()
        gc.collect()
    lines = [r.getMessage() for r in caplog.records if r.name == "server.gc_watch"]
    assert len(lines) == 1, lines
    assert lines[0].startswith("garbage collection of generation 2 held every thread for ")


def test_a_short_collection_is_not_logged_and_uninstall_stops_the_watch(watch, caplog) -> None:
    watch.install(warn_ms=1e9)
    with caplog.at_level(logging.WARNING, logger="server.gc_watch"):
        gc.collect()
    watch.uninstall()
    watch.install(warn_ms=0.0)
    watch.uninstall()
    with caplog.at_level(logging.WARNING, logger="server.gc_watch"):
        gc.collect()
    assert not [r for r in caplog.records if r.name == "server.gc_watch"]
    assert not [c for c in gc.callbacks if isinstance(c, gc_watch._Watch)]


def test_freezing_the_start_up_objects_takes_them_out_of_a_full_collections_walk() -> None:
    before = len(gc.get_objects())
    try:
        frozen = gc_watch.freeze_startup()
        assert frozen >= 0.5 * before  # what was alive is frozen
        assert len(gc.get_objects()) < 0.5 * before  # and a collection no longer walks it
    finally:
        gc.unfreeze()
