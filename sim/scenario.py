"""Scenarios: the simulated world, its target, distractors, occluders, camera and vehicle start.

A scenario is a YAML file in configs/scenarios/ (loaded by name) or anywhere (loaded by path), validated
by the pydantic models below (unknown keys are refused). Frames: local NED, metres; angles in degrees,
yaw/heading from north, clockwise positive. Heights are metres above the ground (the ground is d = 0).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from sim.motion import MotionSpec

GroundTexture = Literal["grass", "gravel", "brick"]
PhotoName = Literal["coffee", "chelsea"]


class ScenarioError(ValueError):
    """A scenario cannot be found, read or validated. The message is one clear line."""


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GroundSpec(_Spec):
    """The ground plane: a photographic texture tiled over a square of side `extent_m` centred on 0."""

    texture: GroundTexture = "grass"
    tile_m: float = Field(default=4.0, gt=0.1, le=100.0)
    extent_m: float = Field(default=100.0, gt=1.0, le=5_000.0)
    tint: tuple[float, float, float] | None = None
    outside_rgb: tuple[int, int, int] = (96, 88, 78)


class ElementSpec(_Spec):
    """A flat object lying on the ground: an AprilTag 36h11 or a photographed object cut from its photo.

    `size_m` is the side of the quad's longer edge (an AprilTag's includes its one-cell white border).
    The texture's top edge points along the element's yaw: `yaw_deg`, plus the direction of travel when
    `face_motion` is set. `hue_shift_deg` recolours a photo (a look-alike distractor).
    """

    kind: Literal["apriltag", "photo"] = "apriltag"
    tag_id: int = Field(default=0, ge=0, le=586)
    photo: PhotoName = "coffee"
    size_m: float = Field(default=0.6, gt=0.01, le=50.0)
    motion: MotionSpec = Field(default_factory=MotionSpec)
    face_motion: bool = False
    yaw_deg: float = 0.0
    hue_shift_deg: float = Field(default=0.0, ge=-180.0, le=180.0)


class OccluderSpec(_Spec):
    """A textured panel above the ground that sweeps between the camera and the target on a schedule.

    Sweeps start at `start_s` and repeat every `period_s` (0: once); each lasts `sweep_s`, moving the panel
    `travel_m` along bearing `direction_deg`, centred (at mid-sweep) on the camera-to-target line of sight
    at `height_m` (`anchor: line_of_sight`) or straight above the target (`anchor: target`). Between sweeps
    the panel is absent.
    """

    size_m: tuple[float, float] = (1.5, 1.5)
    height_m: float = Field(default=2.0, gt=0.0, le=200.0)
    texture: Literal["brick", "gravel", "grass", "plain"] = "brick"
    anchor: Literal["line_of_sight", "target"] = "line_of_sight"
    start_s: float = Field(default=5.0, ge=0.0)
    period_s: float = Field(default=15.0, ge=0.0)
    sweep_s: float = Field(default=4.0, gt=0.0)
    travel_m: float = Field(default=4.0, ge=0.0, le=1_000.0)
    direction_deg: float = 90.0

    @model_validator(mode="after")
    def _period_fits_sweep(self) -> OccluderSpec:
        if 0.0 < self.period_s < self.sweep_s:
            raise ValueError(f"period_s {self.period_s} is shorter than sweep_s {self.sweep_s}")
        return self


class SensorSpec(_Spec):
    """The camera's sensor and optics (sim/sensor.py), used unless `tar-sim --camera clean`.

    The rendered image is the scene's radiance in full sun at the reference exposure (`exposure_ref_s`,
    gain 1). Auto-exposure scales it by exposure x gain towards `ae_target` (mean grey level / 255,
    centre-weighted), lagging a brightness change with time constant `ae_tau_s`; exposure grows first, up
    to `exposure_max_s`, then gain, up to `gain_max`. Motion blur smears the scene's image motion (the
    vehicle's, and each moving element's own) over the exposure; the rolling shutter reads rows from top
    to bottom over `readout_s` (0: global shutter). Noise: shot noise of `full_well_e` electrons at 255
    grey levels (gain 1) plus `read_noise_e` electrons of read noise, both amplified by the gain.
    Vignetting: `vignetting` is the share of light lost in the image corners (radial, quadratic).
    Lens: radial distortion `distortion_k1`, `distortion_k2` on normalised image coordinates (sim/lens.py;
    k1 < 0 barrel, as a wide-angle lens, e.g. -0.08; both 0, the default: a pinhole, see docs/benchmarks.md
    "Simulator camera with sensor effects" for why it is not on by default yet).
    `seed` seeds the noise (tar-sim --seed adds to it).
    """

    exposure_ref_s: float = Field(default=0.004, gt=0.0, le=0.1)
    exposure_max_s: float = Field(default=0.02, gt=0.0, le=0.2)
    gain_max: float = Field(default=8.0, ge=1.0, le=64.0)
    ae_target: float = Field(default=0.36, gt=0.05, lt=0.95)
    ae_tau_s: float = Field(default=0.4, ge=0.0, le=10.0)
    motion_blur: bool = True
    readout_s: float = Field(default=0.025, ge=0.0, le=0.1)
    full_well_e: float = Field(default=4000.0, gt=10.0, le=1e6)
    read_noise_e: float = Field(default=4.0, ge=0.0, le=1000.0)
    vignetting: float = Field(default=0.3, ge=0.0, lt=1.0)
    distortion_k1: float = Field(default=0.0, ge=-0.3, le=0.3)
    distortion_k2: float = Field(default=0.0, ge=-0.3, le=0.3)
    seed: int = Field(default=0, ge=0)

    @model_validator(mode="after")
    def _exposures(self) -> SensorSpec:
        if self.exposure_max_s < self.exposure_ref_s:
            raise ValueError(
                f"exposure_max_s {self.exposure_max_s} is below exposure_ref_s {self.exposure_ref_s}"
            )
        return self


class CameraSpec(_Spec):
    """The drone's pinhole camera.

    `tilt_deg` is the pitch of the optical axis from the body's forward axis (-90: straight down, 0: ahead).
    `noise_std` is the std of additive Gaussian noise in grey levels; `motion_blur` smears along the image
    motion during `exposure_s` (both for `tar-sim --camera clean` only: the default camera's noise and
    blur come from `sensor`). The target counts as visible when at least `visible_min_fraction` of its
    projected area is inside the image and not covered by an occluder.
    """

    width: int = Field(default=640, ge=32, le=4096)
    height: int = Field(default=480, ge=32, le=4096)
    hfov_deg: float = Field(default=70.0, gt=5.0, lt=170.0)
    tilt_deg: float = Field(default=-90.0, ge=-90.0, le=30.0)
    grayscale: bool = False
    noise_std: float = Field(default=2.0, ge=0.0, le=50.0)
    motion_blur: bool = False
    exposure_s: float = Field(default=0.01, ge=0.0, le=0.2)
    mount_down_m: float = Field(default=-0.1, ge=-2.0, le=2.0)
    visible_min_fraction: float = Field(default=0.5, gt=0.0, le=1.0)
    sky_rgb: tuple[int, int, int] = (186, 204, 222)
    sensor: SensorSpec = Field(default_factory=SensorSpec)

    @model_validator(mode="after")
    def _even_size(self) -> CameraSpec:
        if self.width % 2 or self.height % 2:
            raise ValueError(f"image size {self.width}x{self.height} must be even (H.264 needs it)")
        return self


class CloudSpec(_Spec):
    """Cloud shadows: `count` soft round shadows (Gaussian, std `size_m`) seeded over a square of side
    `period_m` that tiles the ground, drifting at `speed_m_s` towards bearing `direction_deg`; under a
    cloud's centre the light falls to `brightness` of full sun."""

    count: int = Field(default=6, ge=1, le=64)
    size_m: float = Field(default=2.0, gt=0.1, le=100.0)
    period_m: float = Field(default=30.0, gt=1.0, le=1000.0)
    speed_m_s: float = Field(default=0.6, ge=0.0, le=30.0)
    direction_deg: float = 45.0
    brightness: float = Field(default=0.4, ge=0.0, le=1.0)
    seed: int = Field(default=0, ge=0)


class ShadeSpec(_Spec):
    """A sun/shade boundary (a building's or a tree line's shadow edge): the ground beyond a straight edge
    is in shade (`brightness` of full sun); the edge, `softness_m` wide (penumbra), faces bearing
    `direction_deg` and sweeps back and forth over `travel_m` around `center` at `speed_m_s`."""

    center: tuple[float, float] = (0.0, 0.0)
    direction_deg: float = 90.0
    travel_m: float = Field(default=8.0, ge=0.0, le=1000.0)
    speed_m_s: float = Field(default=0.5, ge=0.0, le=30.0)
    softness_m: float = Field(default=0.4, gt=0.0, le=100.0)
    brightness: float = Field(default=0.4, ge=0.0, le=1.0)


class LightingSpec(_Spec):
    """Sunlight on the ground (sim/lighting.py): full sun (1.0) darkened by cloud shadows and a shade edge;
    the product never falls below `min_brightness`."""

    clouds: CloudSpec | None = None
    shade: ShadeSpec | None = None
    min_brightness: float = Field(default=0.4, ge=0.0, le=1.0)


class WindSpec(_Spec):
    """Wind on the vehicle (sim.dynamics.WindGusts): a mean wind plus seeded Ornstein-Uhlenbeck gusts of
    `gust_std_m_s` per horizontal axis (a quarter vertically) with correlation time `gust_tau_s`."""

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = Field(default=1.0, ge=0.0, le=20.0)
    gust_tau_s: float = Field(default=2.0, gt=0.0, le=600.0)
    seed: int = Field(default=0, ge=0)


class VehicleStartSpec(_Spec):
    """The vehicle: it starts landed at local NED (0, 0, 0) facing north, which is the world's origin.

    `home_*` is the geodetic position that origin stands for; `params` overrides PX4 parameters of the
    simulated vehicle by name (e.g. MIS_TAKEOFF_ALT); `wind` (None: still air) blows on it.
    """

    home_lat_deg: float = Field(default=47.397742, ge=-90.0, le=90.0)
    home_lon_deg: float = Field(default=8.545594, ge=-180.0, le=180.0)
    home_alt_m: float = 488.0
    params: dict[str, float] = Field(default_factory=dict)
    wind: WindSpec | None = None


class Scenario(_Spec):
    """One simulated run's world."""

    name: str = "unnamed"
    description: str = ""
    ground: GroundSpec = Field(default_factory=GroundSpec)
    target: ElementSpec = Field(default_factory=ElementSpec)
    distractors: list[ElementSpec] = Field(default_factory=list)
    occluders: list[OccluderSpec] = Field(default_factory=list)
    camera: CameraSpec = Field(default_factory=CameraSpec)
    lighting: LightingSpec = Field(default_factory=LightingSpec)
    vehicle: VehicleStartSpec = Field(default_factory=VehicleStartSpec)

    @model_validator(mode="after")
    def _inside_extent(self) -> Scenario:
        half = self.ground.extent_m / 2.0
        for label, spec in [("target", self.target)] + [
            (f"distractors[{i}]", d) for i, d in enumerate(self.distractors)
        ]:
            n, e = spec.motion.center
            if abs(n) > half or abs(e) > half:
                raise ValueError(f"{label} centre ({n}, {e}) lies outside the ground extent +-{half} m")
        return self


def scenarios_dir() -> Path:
    """The directory of the named scenarios (configs/scenarios/ of this checkout)."""
    return Path(__file__).resolve().parent.parent / "configs" / "scenarios"


def scenario_names() -> list[str]:
    """Names of the scenarios in scenarios_dir(), sorted."""
    return sorted(p.stem for p in scenarios_dir().glob("*.yaml"))


def _resolve(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    path = Path(text)
    if text.endswith((".yaml", ".yml")) or path.parent != Path("."):
        if not path.is_file():
            raise ScenarioError(f"scenario file {path} does not exist")
        return path
    candidate = scenarios_dir() / f"{text}.yaml"
    if not candidate.is_file():
        known = ", ".join(scenario_names()) or "none"
        raise ScenarioError(f"unknown scenario {text!r} (known: {known}; or give a path to a .yaml file)")
    return candidate


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"]) or "(top level)"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{where}: {err['msg']}{more}"


def parse_scenario(data: object, label: str = "scenario") -> Scenario:
    """Validate a scenario from a mapping (as read from YAML).

    Raises:
        ScenarioError: the data is not a mapping or a value is invalid (one line naming the field).
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{label}: must be a mapping of sections, got {type(data).__name__}")
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(f"{label}: {_first_error(exc)}") from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by name (configs/scenarios/NAME.yaml) or by path to a YAML file.

    Raises:
        ScenarioError: unknown name, missing/unreadable file, bad YAML or an invalid value.
    """
    path = _resolve(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ScenarioError(f"cannot read scenario {path}: {reason}") from None
    data = {} if data is None else data
    if isinstance(data, dict):
        data.setdefault("name", path.stem)
    return parse_scenario(data, label=f"scenario {path.name}")
