"""The paper's experiment cases in simulation, one evaluation run, and the results table.

Case names follow the paper (target_algorithm_modality_obstruction): target apriltag | turtle (our
photographed object stands in for the toy turtle), algorithm fan (the pipeline) or oracle (the servo on
the truth box: the controller alone), modality bb (box) | dino (image template) | click, obstruction
no | o. The paper's real-flight numbers (its Results table, mean DTW in metres) are in PAPER_MEAN_DTW_M.

One run (`run_case`): tar-sim on free ports, the mission engine against it (real RTSP, real MAVSDK, truth
over UDP), take off, fly over the target by the truth stream (`runner.approach`), give the query (box or
click from the truth box of the first record where the target is visible and near the image centre, i.e.
once the approach has brought the drone over it, as an operator would; template:
the target's own texture, rotated 20 deg and rescaled, never a frame crop), keep flying over the target
until it has been tracked for 1 s without a break, engage,
follow, STOP, land; then summary.json + figures from the run folder (server.evaluation.report).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import platform
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2

from server.evaluation.report import CENSOR_VISIBLE_S, write_report
from server.eventlog import add_handler, level_from_env
from server.experiments import runner
from server.experiments.mission_like import MissionLike
from server.experiments.sim_process import SimEndpoints, SimProcess
from server.pipeline.types import Box, Click, Query, Template

PAPER_MEAN_DTW_M: dict[str, float] = {
    "turtle_fan_bb_no": 0.98,
    "turtle_fan_dino_no": 0.62,
    "apriltag_fan_bb_no": 0.98,
    "apriltag_fan_dino_no": 0.67,
    "apriltag_fan_dino_o": 1.56,
    "turtle_fan_dino_o": 1.65,
    "apriltag_vtm_node": 0.80,
}
MODALITY_TAG = {"box": "bb", "template": "dino", "click": "click"}
GOAL_DTW_M = {"no": 0.3, "o": 0.5}
# Eval lets the automatic re-detection resume the follow after a ~3 s occlusion instead of the watchdog's
# Hold at 3 s (the velocity is still zeroed 0.3 s after the target data goes stale).
EVAL_FLIGHT = {"hold_after_s": 15.0}


@dataclass(frozen=True)
class Case:
    """One evaluation case: a scenario, a query modality and a perception."""

    target: str
    modality: str
    obstruction: bool
    perception: str = "pipeline"
    world: str = ""  # a scenario of its own (the hard suite's); "" for the paper's sine/obstruction pair

    @property
    def name(self) -> str:
        algo = "fan" if self.perception == "pipeline" else "oracle"
        if self.world:
            return f"{self.world}_{algo}_{MODALITY_TAG[self.modality]}"
        return f"{self.target}_{algo}_{MODALITY_TAG[self.modality]}_{'o' if self.obstruction else 'no'}"

    @property
    def scenario(self) -> str:
        return self.world or f"{self.target}_{'obstruction' if self.obstruction else 'sine'}"


def paper_suite() -> list[Case]:
    """The paper's cases (target x box/template x obstruction), click, and oracle rows."""
    cases = [
        Case(t, m, o) for t in ("apriltag", "turtle") for m in ("box", "template") for o in (False, True)
    ]
    cases += [Case("apriltag", "click", False), Case("turtle", "click", False)]
    cases += [Case("apriltag", "box", o, "oracle") for o in (False, True)]
    return cases


def case_for(scenario: str, modality: str, perception: str) -> tuple[str, Case | None]:
    """(display name, Case if the scenario is one of the paper's) for a `--scenario` run."""
    for c in paper_suite():
        if c.scenario == scenario and c.modality == modality:
            c = Case(c.target, modality, c.obstruction, perception)
            return c.name, c
    return f"{Path(scenario).stem}_{perception}_{MODALITY_TAG[modality]}", None


# ---------------------------------------------------------------------------------------- queries
def scenario_file(name_or_path: str) -> Path:
    """The scenario's file (a name from configs/scenarios, or a path). tar-sim alone reads what is in it;
    this only checks that there is one. Raises ValueError when there is none."""
    p = Path(name_or_path)
    if not p.suffix:
        p = Path(__file__).resolve().parents[2] / "configs" / "scenarios" / f"{name_or_path}.yaml"
    if not p.is_file():
        raise ValueError(f"cannot read scenario {name_or_path!r}: no file {p}")
    return p


@contextlib.contextmanager
def _gcs_log(path: Path) -> Iterator[None]:
    """Copy the `server` loggers' INFO lines (or $TAR_GCS_LOG_LEVEL's) into `path` while the block runs."""
    handler = logging.FileHandler(path, encoding="utf-8")
    log = add_handler(handler)
    level = log.level
    wanted, warning = level_from_env()
    log.setLevel(min(level or wanted, wanted))
    if warning:
        log.warning("%s", warning)
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(level)
        handler.close()


def read_template(path: Path) -> Template:
    """The template picture tar-sim wrote (`--template`, sim/template.py) as a Template query.

    Raises:
        EvalError: the file is missing or not a picture.
    """
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise runner.EvalError(f"tar-sim wrote no readable template picture at {path}")
    return Template(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def truth_query(
    rec: dict[str, Any] | None, modality: str, size: tuple[int, int], centre_px: float = 60.0
) -> Box | Click | None:
    """Box or Click from a truth record whose visible target's box centre lies within centre_px of the
    image centre (the drone is over it), else None."""
    if not rec or not rec.get("visible") or not rec.get("target_box"):
        return None
    x0, y0, x1, y1 = rec["target_box"]
    w, h = size
    if abs((x0 + x1 - w) / 2.0) > centre_px or abs((y0 + y1 - h) / 2.0) > centre_px:
        return None
    return Box(x0, y0, x1, y1) if modality == "box" else Click((x0 + x1) / 2.0, (y0 + y1) / 2.0)


# ---------------------------------------------------------------------------------------- one run
def eval_settings(ep: SimEndpoints, runs_dir: Path, config: str | None):
    """Settings for the GCS against this simulator (the lens tar-sim announced, EVAL_FLIGHT)."""
    from server.settings import load_settings

    pitch = ep.camera_pitch_deg if ep.camera_pitch_deg is not None else -90.0
    hfov = ep.hfov_deg if ep.hfov_deg is not None else 70.0
    return load_settings(
        config,
        connection={"video_url": ep.video_url, "mavlink_url": ep.mavlink_url, "truth_url": ep.truth_url},
        flight={
            **EVAL_FLIGHT,
            "camera_pitch_deg": min(0.0, max(-90.0, pitch)),
            "camera_hfov_deg": hfov,
        },
        server={"runs_dir": str(runs_dir)},
    )


async def _fly_case(
    mission: MissionLike, modality: str, template: Query | None, duration_s: float, say: runner.Progress
) -> Path:
    oracle = mission.perception == "oracle"
    await runner.wait_ready(mission, say, truth=True)
    await runner.take_off(mission, say)
    given: list[Query] = []
    steady = runner.SteadyTracking(mission)  # keep flying over the target until the track holds

    async def step() -> bool:
        size = mission.vision.frame_size
        assert size is not None  # set at the first frame, which wait_ready waited for; never unset
        if oracle:
            rec = mission.truth.latest
            return truth_query(rec, "box", size) is not None
        if not given:
            q = template or truth_query(mission.truth.latest, modality, size)
            if q is not None:
                await runner.give_query(mission, q)
                given.append(q)
                say(f"query given: {type(q).__name__.lower()}")
            return False
        return steady()

    await runner.approach(mission, step)
    say("tracking" if not oracle else "target in view (oracle)")
    return await runner.follow(mission, duration_s, say)


async def run_case(
    scenario: str, modality: str, perception: str, duration_s: float, out_dir: Path, *,
    config: str | None = None, progress: runner.Progress = print, name: str | None = None,
    camera: str = "sensor",
) -> dict[str, Any]:  # fmt: skip
    """One evaluation run into out_dir (summary.json, trajectory.png, dtw.png, runs/, sim.log, gcs.log: the
    GCS's own log lines, e.g. every loss, re-detection and re-centring of the tracker, with reasons, and
    sim_truth.jsonl: tar-sim's truth of every frame from its start, the query phase included).
    `camera`: tar-sim's camera, "sensor" (its default: a real camera's effects) or "clean".

    Raises:
        runner.EvalError / FlightError / PipelineError: a step failed (the vehicle was landed first).
    """
    from server.mission import Mission

    scenario_file(scenario)  # a missing one is bad input, before anything starts
    wants_template = modality == "template" and perception == "pipeline"
    template_path = out_dir / "template.png" if wants_template else None  # tar-sim writes it
    await asyncio.to_thread(out_dir.mkdir, parents=True, exist_ok=True)
    t0 = time.time()
    sim_process = SimProcess(
        scenario, log_path=out_dir / "sim.log", camera=camera, truth_path=out_dir / "sim_truth.jsonl",
        template_path=template_path,
    )  # fmt: skip
    with sim_process as sim, _gcs_log(out_dir / "gcs.log"):
        ep = sim.start()
        progress(f"tar-sim up: {ep.video_url}, {ep.mavlink_url}, truth {ep.truth_url}")
        template = read_template(template_path) if template_path is not None else None
        settings = eval_settings(ep, out_dir / "runs", config)
        mission = Mission(settings, perception=perception, viz=False, runs_dir=out_dir / "runs")
        await mission.start()
        ended: str | None = None
        try:
            try:
                folder = await _fly_case(mission, modality, template, duration_s, progress)
            except runner.FollowEndedError as exc:  # the run until then is a result: score it
                folder, ended = exc.folder, str(exc)
                progress(ended)
            await runner.land(mission, progress)
        except BaseException:
            await asyncio.shield(runner.land_safely(mission, progress))
            raise
        finally:
            await mission.stop()
    extra = {"case": name or scenario, "scenario": scenario, "modality": modality,
             "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t0)),
             "follow_s": duration_s, "ended_early": ended, "camera": camera}  # fmt: skip
    return write_report(folder, out_dir, oracle=perception == "oracle", extra=extra)


# ---------------------------------------------------------------------------------------- table
def _fmt(x: Any, nd: int = 2) -> str:
    if x is None:
        return "-"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def median_run(
    runs: list[tuple[dict[str, Any] | None, str | None]],
) -> tuple[dict[str, Any] | None, str | None]:
    """The median of a case's repeated runs by mean DTW: (summary, None), or (None, error) when the median
    run failed. A failed run ranks worst; of an even number the worse middle run is taken. The summary
    gains `runs_mean_dtw_m`: every run's mean DTW in run order (None for a failed run).

    Args:
        runs: (summary, None) or (None, error message) per run, in run order; at least one.
    """
    if not runs:
        raise ValueError("median_run needs at least one run")
    ranked = sorted(runs, key=lambda r: r[0]["mean_dtw_m"] if r[0] is not None else math.inf)
    summary, err = ranked[len(ranked) // 2]
    if summary is None:
        return None, err
    every = [r[0]["mean_dtw_m"] if r[0] is not None else None for r in runs]
    return {**summary, "runs_mean_dtw_m": every}, None


def results_table(rows: list[tuple[Case, dict[str, Any] | None, str | None]]) -> str:
    """Markdown table: our simulated runs beside the paper's real flights (a repeated case: its median
    run, see median_run, with every run's mean DTW in brackets)."""
    head = ("| case | perception | sim mean DTW (m) | paper mean DTW (m, real) | goal (m) | met | tracked | "
            "redetections | unrecovered losses | reacquire (s) | box IoU |")  # fmt: skip
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for case, s, err in rows:
        goal = GOAL_DTW_M["o" if case.obstruction else "no"]
        if s is None:
            lines.append(f"| {case.name} | {case.perception} | failed: {err} | "
                         f"{_fmt(PAPER_MEAN_DTW_M.get(case.name))} | {goal} | no | | | | | |")  # fmt: skip
            continue
        early = s.get("ended_early")
        met = "yes" if s["mean_dtw_m"] <= goal and not s["unrecovered_losses"] and not early else "no"
        met += f" (ended early: {early.split(': ', 1)[-1]})" if early else ""
        re_s = ", ".join(f"{x:.1f}" for x in s["reacquire_s"]) or "-"
        unrec = f"{s['unrecovered_losses']}" + (
            f" (+{s['censored_losses']} censored)" if s.get("censored_losses") else ""
        )
        every = s.get("runs_mean_dtw_m") or []
        dtw = f"{s['mean_dtw_m']:.3f}" + (
            " (" + ", ".join("failed" if v is None else f"{v:.2f}" for v in every) + ")"
            if len(every) > 1
            else ""
        )
        lines.append(
            f"| {case.name} | {case.perception} | {dtw} | "
            f"{_fmt(PAPER_MEAN_DTW_M.get(case.name))} | {goal} | {met} | {_fmt(s['tracked_fraction'])} | "
            f"{s['redetections']} | {unrec} | {re_s} | {_fmt(s['box_iou_mean'])} |"
        )
    lines.append(f"| apriltag_vtm_node (paper only: VOXL AprilTag) | - | - | "
                 f"{PAPER_MEAN_DTW_M['apriltag_vtm_node']} | | | | | | | |")  # fmt: skip
    return "\n".join(lines)


def machine_line() -> str:
    import os

    load = os.getloadavg()[1] if hasattr(os, "getloadavg") else float("nan")
    return (f"{platform.node() or 'unknown host'}: {os.cpu_count()} CPU cores, {platform.machine()}, no GPU,"
            f" load average {load:.1f} over the last 5 min")  # fmt: skip


CAMERA_NOTE = {
    "sensor": "tar-sim's default camera, with a real camera's effects (sim/sensor.py: lighting, auto-exposure"
    " with a 0.4 s lag, motion blur, rolling shutter 25 ms, vignetting 30 %, shot and read noise; H.264 CBR"
    " 2048 kbit/s)",
    "clean": "tar-sim's clean camera (`--camera clean`: the plain render with 2 grey levels of noise;"
    " H.264 CBR 2048 kbit/s)",
}


def results_markdown(
    table: str, duration_s: float, seconds: float, repeat: int = 1, camera: str = "sensor"
) -> str:
    """docs/results.md: the table with date, machine and how it was made."""
    rep = (f" --repeat {repeat}" if repeat > 1 else "") + (" --camera clean" if camera == "clean" else "")
    each = (f" Each row is the median of {repeat} runs of its case by mean DTW (every run's mean DTW in"
            " brackets; the other columns are the median run's).") if repeat > 1 else ""  # fmt: skip
    return "\n".join([
        "# Results: the paper's cases in simulation",
        "",
        f"Made by `tar-gcs eval --suite paper --duration {duration_s:g}{rep}` on"
        f" {time.strftime('%Y-%m-%d %H:%M')} ({machine_line()}; the suite took {seconds / 60:.1f} min)."
        + each,
        "",
        "Simulated runs (tar-sim: PX4-like vehicle over MAVLink, rendered camera over RTSP, truth stream)"
        " beside the TAR paper's real flights (Vicon). Mean DTW is over the horizontal N-E trajectories of"
        " drone and target from engage to STOP, 10 Hz. Goals: <= 0.3 m without obstruction, <= 0.5 m with; no"
        " unrecovered loss. `met` needs both. A loss still open at STOP counts as censored, not"
        f" unrecovered, when the truth shows the target visible for less than {CENSOR_VISIBLE_S:g} s after it"
        " (the run ended while the target was hidden or had just come back). Oracle rows feed the servo the"
        " truth box (the controller alone).",
        f"Camera: {CAMERA_NOTE[camera]}.",
        f"Eval settings beyond the defaults: {EVAL_FLIGHT} (the follow survives a ~3 s occlusion).",
        "",
        table,
        "",
    ])  # fmt: skip
