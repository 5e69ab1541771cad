"""Identity scores (server.evaluation.report.identity_scores), truth.csv's distractors cell, and the hard
suite's cases and table (server.experiments.hard)."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.evaluation.records import RunRecorder, distractor_cell, load_run, parse_distractor_cell
from server.evaluation.report import identity_scores, summarize_run
from server.experiments.hard import GOAL_HARD_DTW_M, hard_markdown, hard_met, hard_suite, hard_table
from sim.scenario import load_scenario

TARGET = [100.0, 100.0, 140.0, 140.0]
LOOKALIKE = [160.0, 100.0, 200.0, 140.0]  # 20 px to the right of the target: no overlap with it


def _run(tmp_path: Path, track: list[tuple[str, list[float] | None]], distractors: bool = True) -> Path:
    """A run folder: one truth row and one track row per frame (truth 10 ms before the frame), the
    target still at TARGET and one look-alike (id 7) at LOOKALIKE."""
    folder = tmp_path / "run"
    rec = RunRecorder(folder, {"scenario": "test"}, flush_s=0.0)
    cell = distractor_cell([{"id": 7, "box": LOOKALIKE}, {"id": 8, "box": None}] if distractors else [])
    for i, (state, box) in enumerate(track):
        t = 100.0 + i / 30.0
        rec.record("truth", {"t": t - 0.01, "frame": i, "drone_n": 0.01 * i, "drone_e": 0.0, "drone_d": -5.0,
                             "target_n": 0.01 * i, "target_e": 0.0, "target_d": 0.0, "visible": 1,
                             **dict(zip(("box_x0", "box_y0", "box_x1", "box_y1"), TARGET, strict=True)),
                             "distractors": cell})  # fmt: skip
        b = box or [None] * 4
        rec.record("track", {"t": t, "frame": i, "state": state, "score": 0.9,
                             "x0": b[0], "y0": b[1], "x1": b[2], "y1": b[3]})  # fmt: skip
    rec.close({"reason": "test"})
    return folder


def _shift(box: list[float], dx: float) -> list[float]:
    return [box[0] + dx, box[1], box[2] + dx, box[3]]


def test_distractor_cell_round_trips_and_drops_boxless_ones() -> None:
    cell = distractor_cell([{"id": 3, "box": [1.0, 2.0, 3.5, 4.0]}, {"id": 4, "box": None}])
    assert parse_distractor_cell(cell) == {3: (1.0, 2.0, 3.5, 4.0)}
    assert distractor_cell([]) == ""
    assert distractor_cell(None) == ""
    for bad in ("", float("nan"), "not json", "[[1, 2]]"):
        assert parse_distractor_cell(bad) == {}


def test_tracking_the_target_scores_no_switch_and_no_false_adoption(tmp_path: Path) -> None:
    track = [("acquiring", None)] + [("tracking", _shift(TARGET, 3.0))] * 20
    assert identity_scores(load_run(_run(tmp_path, track))) == {
        "identity_switch_frames": 0, "identity_switches": 0, "false_adoptions": 0}  # fmt: skip


def test_a_drift_onto_a_lookalike_is_one_switch_episode_with_its_frames(tmp_path: Path) -> None:
    # 5 frames on the look-alike, back on the target, 3 more on it: 2 episodes, 8 frames
    track = [("tracking", TARGET)] * 5 + [("tracking", _shift(LOOKALIKE, -4.0))] * 5
    track += [("tracking", TARGET)] * 4 + [("tracking", LOOKALIKE)] * 3 + [("tracking", TARGET)] * 2
    scores = identity_scores(load_run(_run(tmp_path, track)))
    assert scores["identity_switch_frames"] == 8
    assert scores["identity_switches"] == 2
    assert scores["false_adoptions"] == 0


def test_a_box_between_both_counts_for_the_better_overlap(tmp_path: Path) -> None:
    between_target = [110.0, 100.0, 150.0, 140.0]  # IoU 0.6 with the target, 0 with the look-alike
    between_lookalike = [145.0, 100.0, 185.0, 140.0]  # IoU 0.6 with the look-alike, 0 with the target
    track = [("tracking", between_target)] * 3 + [("tracking", between_lookalike)] * 2
    assert identity_scores(load_run(_run(tmp_path, track)))["identity_switch_frames"] == 2


def test_reacquiring_a_lookalike_or_the_grass_is_a_false_adoption(tmp_path: Path) -> None:
    grass = [400.0, 300.0, 440.0, 340.0]
    track = [("tracking", TARGET)] * 3 + [("lost", None), ("redetecting", None), ("tracking", LOOKALIKE)]
    track += [("tracking", LOOKALIKE), ("redetecting", None), ("tracking", grass), ("lost", None)]
    track += [("tracking", _shift(TARGET, 2.0))]
    scores = identity_scores(load_run(_run(tmp_path, track)))
    assert scores["false_adoptions"] == 2  # the look-alike and the grass; the last re-acquisition is right
    assert scores["identity_switches"] == 1
    assert scores["identity_switch_frames"] == 2


def test_without_distractors_only_adoptions_off_the_target_count(tmp_path: Path) -> None:
    track = [("tracking", LOOKALIKE)] * 4
    scores = identity_scores(load_run(_run(tmp_path, track, distractors=False)))
    assert scores == {"identity_switch_frames": 0, "identity_switches": 0, "false_adoptions": 1}


def test_the_summary_carries_the_identity_scores(tmp_path: Path) -> None:
    track = [("tracking", TARGET)] * 10 + [("tracking", LOOKALIKE)] * 10
    summary = summarize_run(_run(tmp_path, track))
    assert summary["identity_switches"] == 1
    assert summary["identity_switch_frames"] == 10
    assert summary["false_adoptions"] == 0


def test_hard_suite_cases_are_the_hard_scenarios_with_box_and_template() -> None:
    cases = hard_suite()
    assert {(c.scenario, c.modality) for c in cases} == {
        (s, m) for s in ("turtle_lookalikes", "apriltag_shadows", "turtle_fast", "turtle_long_occlusion")
        for m in ("box", "template")
    }  # fmt: skip
    for c in cases:
        assert load_scenario(c.scenario).vehicle.wind is not None
        assert c.name.startswith(c.scenario)
    assert len({c.name for c in cases}) == len(cases)


def _summary(**over: object) -> dict:
    base = {"mean_dtw_m": 0.4, "unrecovered_losses": 0, "censored_losses": 0, "identity_switches": 0,
            "identity_switch_frames": 0, "false_adoptions": 0, "redetections": 1, "tracked_fraction": 0.9,
            "reacquire_s": [1.5], "box_iou_mean": 0.7, "ended_early": None}  # fmt: skip
    return {**base, **over}


@pytest.mark.parametrize(
    ("over", "met"),
    [({}, True), ({"mean_dtw_m": GOAL_HARD_DTW_M + 0.01}, False), ({"identity_switches": 1}, False),
     ({"unrecovered_losses": 1}, False), ({"ended_early": "follow ended after 3 s: watchdog"}, False)],
)  # fmt: skip
def test_a_hard_row_meets_its_goal_only_with_no_switch_and_no_unrecovered_loss(over: dict, met: bool) -> None:
    assert hard_met(_summary(**over)) is met


def test_hard_table_and_markdown_show_each_row(tmp_path: Path) -> None:
    cases = hard_suite()[:3]
    rows = [(cases[0], _summary(), None), (cases[1], _summary(identity_switches=2, identity_switch_frames=40),
            None), (cases[2], None, "tar-sim hung")]  # fmt: skip
    table = hard_table(rows)
    lines = table.splitlines()
    assert len(lines) == 2 + 3
    assert "| yes |" in lines[2]
    assert "| no | 2 (40) |" in lines[3]
    assert "failed: tar-sim hung" in lines[4]
    text = hard_markdown(table, 30.0, 600.0)
    assert "--suite hard --duration 30" in text
    assert table in text
