"""The hard suite (issue 13): tar-sim's worlds made as hard as real flights, and its results table.

Cases: the four hard scenarios of configs/scenarios/ (turtle_lookalikes, apriltag_shadows, turtle_fast,
turtle_long_occlusion: each documented in its YAML), each with a box and a template query, flown by the
pipeline through the default camera (tar-sim --camera sensor: lighting, auto-exposure, motion blur,
rolling shutter, vignetting, noise, H.264 at 2 Mbit/s) and a gusty wind. `tar-gcs eval --suite hard`
runs them (server.commands.eval) and writes docs/results-hard.md with hard_markdown.

Goal per row (issue 13): mean DTW <= GOAL_HARD_DTW_M, no identity switch and no unrecovered loss.
"""

from __future__ import annotations

import time
from typing import Any

from server.evaluation.report import CENSOR_VISIBLE_S
from server.experiments.suite import CAMERA_NOTE, EVAL_FLIGHT, Case, machine_line

HARD_SCENARIOS = ("turtle_lookalikes", "apriltag_shadows", "turtle_fast", "turtle_long_occlusion")
GOAL_HARD_DTW_M = 0.6  # the paper's real flights reached 0.62-0.98 m without obstruction


def hard_suite() -> list[Case]:
    """The hard scenarios x box and template queries, pipeline perception."""
    return [
        Case(world.split("_", 1)[0], modality, False, world=world)
        for world in HARD_SCENARIOS
        for modality in ("box", "template")
    ]


def hard_met(s: dict[str, Any]) -> bool:
    """A run meets the hard goal: DTW within GOAL_HARD_DTW_M, no identity switch, no unrecovered loss,
    and the follow lasted its duration."""
    return (
        s["mean_dtw_m"] <= GOAL_HARD_DTW_M
        and not s.get("identity_switches")
        and not s["unrecovered_losses"]
        and not s.get("ended_early")
    )


def _dtw_cell(s: dict[str, Any]) -> str:
    every = s.get("runs_mean_dtw_m") or []
    runs = ", ".join("failed" if v is None else f"{v:.2f}" for v in every)
    return f"{s['mean_dtw_m']:.3f}" + (f" ({runs})" if len(every) > 1 else "")


def hard_table(rows: list[tuple[Case, dict[str, Any] | None, str | None]]) -> str:
    """Markdown table of the hard suite (a repeated case: its median run, every run's DTW in brackets)."""
    head = ("| case | mean DTW (m) | goal (m) | met | identity switches (frames) | false adoptions | "
            "redetections | unrecovered losses | tracked | reacquire (s) | box IoU |")  # fmt: skip
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for case, s, err in rows:
        if s is None:
            lines.append(f"| {case.name} | failed: {err} | {GOAL_HARD_DTW_M} | no | | | | | | | |")
            continue
        early = s.get("ended_early")
        met = ("yes" if hard_met(s) else "no") + (
            f" (ended early: {early.split(': ', 1)[-1]})" if early else ""
        )
        unrec = f"{s['unrecovered_losses']}" + (
            f" (+{s['censored_losses']} censored)" if s.get("censored_losses") else ""
        )
        re_s = ", ".join(f"{x:.1f}" for x in s["reacquire_s"]) or "-"
        ids = f"{s.get('identity_switches', '-')} ({s.get('identity_switch_frames', '-')})"
        adopt, tracked, iou = (
            s.get("false_adoptions", "-"),
            _fmt(s["tracked_fraction"]),
            _fmt(s["box_iou_mean"]),
        )
        lines.append(
            f"| {case.name} | {_dtw_cell(s)} | {GOAL_HARD_DTW_M} | {met} | {ids} | {adopt} | "
            f"{s['redetections']} | {unrec} | {tracked} | {re_s} | {iou} |"
        )
    return "\n".join(lines)


def _fmt(x: Any) -> str:
    return "-" if x is None else f"{x:.2f}" if isinstance(x, float) else str(x)


def hard_markdown(
    table: str, duration_s: float, seconds: float, repeat: int = 1, camera: str = "sensor"
) -> str:
    """docs/results-hard.md: the table with date, machine, how it was made and how to read it."""
    rep = (f" --repeat {repeat}" if repeat > 1 else "") + (" --camera clean" if camera == "clean" else "")
    each = (f" Each row is the median of {repeat} runs by mean DTW (every run's in brackets; the other"
            " columns are the median run's).") if repeat > 1 else ""  # fmt: skip
    return "\n".join([
        "# Results: the hard suite (issue 13)",
        "",
        f"Made by `tar-gcs eval --suite hard --duration {duration_s:g}{rep}` on"
        f" {time.strftime('%Y-%m-%d %H:%M')} ({machine_line()}; the suite took {seconds / 60:.1f} min)."
        + each,
        "",
        f"Camera: {CAMERA_NOTE[camera]}. Every hard scenario has a gusty wind (mean 1.8 m/s, gusts"
        " 1 m/s). Goal per row: mean DTW <= 0.6 m, 0 identity switches, 0 unrecovered losses. Identity"
        " switches: episodes of tracked frames whose box overlaps a look-alike's truth box better than the"
        " target's (frames in brackets); false adoptions: (re-)acquisitions whose box misses the target or"
        " fits a look-alike better. A loss still open at STOP is censored, not unrecovered, when the truth"
        f" shows the target visible for less than {CENSOR_VISIBLE_S:g} s after it.",
        f"Eval settings beyond the defaults: {EVAL_FLIGHT}.",
        "",
        table,
        "",
    ])  # fmt: skip
