"""Campaign spec files (TOML, contract in docs/campaign.md) into frozen dataclasses, and the cases.

A spec names one or more base scenarios (a shipped scenario's name, or a path relative to the spec
file), a ``count`` of cases, a ``seed``, and in ``[vary]`` what changes from case to case. Every
problem with a file is one :class:`CampaignError` naming the file, the key, what was found and what
was expected (as planner.scenario does for scenario files).

Distribution rules (each case is a pure function of (spec, seed, index)):

- A ``[vary]`` value is a number (fixed for every case), ``{uniform = [a, b]}`` (a <= b),
  ``{normal = [mu, sigma]}`` (sigma >= 0; a draw outside the key's range is clipped into it) or
  ``{grid = [v1, v2, ..]}``. Keys left out keep their default (the scenario as written).
- Grids are walked, not drawn: the base scenarios are the first axis, then the grid keys in the
  order of :data:`VARY_KEYS`; case ``index`` takes combination ``index mod (product of the sizes)``,
  the first axis varying fastest (with two scenarios, the cases alternate between them).
- Random keys are drawn from ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(index,
  stream)))`` with ``stream`` the key's fixed number in :data:`VARY_KEYS`, which is what
  ``SeedSequence(seed).spawn(..)[index].spawn(..)[stream]`` gives: a key's value does not depend
  on which other keys vary, nor on the count. The flight's own noise (mocap noise, gusts) has its
  seed from stream :data:`FLIGHT_STREAM`.
- ``deck_phase`` is a fraction of the deck's period (:func:`deck_period_s`): the deck's motion is
  shifted by ``deck_phase * period`` seconds (PlatformMotion.shifted), so uniform over [0, 1] is
  every instant of the deck's cycle equally likely.
- Integer keys (``planner_segments``) are rounded to the nearest whole number after drawing.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.scenario import PLATFORM_DOFS, Scenario, ScenarioError, load_scenario, scenarios_dir


class CampaignError(ValueError):
    """A campaign spec that cannot be used; ``str()`` is the one-line message for the user."""


@dataclass(frozen=True)
class VaryKey:
    default: float
    lo: float
    hi: float
    stream: int          # the key's SeedSequence stream: fixed, so adding keys changes no other draw
    integer: bool = False
    unit: str = ""


# what a case may vary: name -> default, valid range, stream. Append only (streams are fixed).
VARY_KEYS: dict[str, VaryKey] = {
    "deck_phase": VaryKey(0.0, 0.0, 1.0, 1, unit="fraction of the deck's period"),
    "mass_scale": VaryKey(1.0, 0.2, 5.0, 2, unit="true mass / nominal"),
    "wind_speed_mps": VaryKey(0.0, 0.0, 30.0, 3, unit="m/s, steady, horizontal"),
    "wind_direction_deg": VaryKey(0.0, -360.0, 360.0, 4, unit="deg from +x (east) towards +y, where the air goes"),
    "wind_gust_mps": VaryKey(0.0, 0.0, 10.0, 5, unit="m/s, std of each horizontal gust component"),
    "mocap_position_noise_m": VaryKey(0.0, 0.0, 0.1, 6, unit="m, std per axis"),
    "mocap_velocity_noise_mps": VaryKey(0.0, 0.0, 1.0, 7, unit="m/s, std per axis"),
    "mocap_delay_s": VaryKey(0.0, 0.0, 0.2, 8, unit="s, whole controller ticks (10 ms)"),
    "start_offset_x_m": VaryKey(0.0, -5.0, 5.0, 9, unit="m, added to the scenario's start"),
    "start_offset_y_m": VaryKey(0.0, -5.0, 5.0, 10, unit="m"),
    "start_offset_z_m": VaryKey(0.0, -5.0, 5.0, 11, unit="m"),
    "planner_segments": VaryKey(100, 10, 400, 12, integer=True, unit="N of the flight's NLP"),
    # the deck's mocap (the samples its motion is estimated from; campaign.deck_estimate)
    "mocap_angle_noise_deg": VaryKey(0.0, 0.0, 5.0, 13, unit="deg, std per Euler angle, the deck's poses"),
    "mocap_dropout_probability": VaryKey(0.0, 0.0, 1.0, 14, unit="chance a deck pose is untracked"),
}
FLIGHT_STREAM = 0
TOP_KEYS = ("name", "scenarios", "count", "seed", "vary")
MAX_COUNT = 1_000_000


@dataclass(frozen=True)
class Fixed:
    value: float


@dataclass(frozen=True)
class Uniform:
    lo: float
    hi: float


@dataclass(frozen=True)
class Normal:
    mu: float
    sigma: float


@dataclass(frozen=True)
class Grid:
    values: tuple[float, ...]


Distribution = Fixed | Uniform | Normal | Grid


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    scenarios: tuple[Scenario, ...]
    count: int
    seed: int
    vary: tuple[tuple[str, Distribution], ...]     # every key of VARY_KEYS, in its order
    source: str = "<memory>"
    fingerprint: str = ""     # of everything but the count: a resumed campaign must match it

    def distribution(self, key: str) -> Distribution:
        return dict(self.vary)[key]


@dataclass(frozen=True)
class CaseInputs:
    """What one case flies: its conditions, with units in the names."""

    index: int
    scenario: str
    deck_phase: float
    deck_shift_s: float
    mass_scale: float
    wind_speed_mps: float
    wind_direction_deg: float
    wind_gust_mps: float
    mocap_position_noise_m: float
    mocap_velocity_noise_mps: float
    mocap_delay_s: float
    start_offset_x_m: float
    start_offset_y_m: float
    start_offset_z_m: float
    planner_segments: int
    mocap_angle_noise_deg: float
    mocap_dropout_probability: float
    flight_seed: int


@dataclass(frozen=True)
class CaseSpec:
    """One case: its inputs and the base scenario it varies (pickled to a worker whole)."""

    inputs: CaseInputs
    scenario: Scenario


# ---------------------------------------------------------------- parsing

def _fail(path: str, key: str, found, expected: str):
    shown = found if isinstance(found, str) and found.startswith("<") else repr(found)
    raise CampaignError(f"{path}: {key}: found {shown}, expected {expected}")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_keys(path: str, table: dict, prefix: str, allowed) -> None:
    for k in table:
        if k not in allowed:
            close = difflib.get_close_matches(k, allowed, n=1)
            _fail(path, f"{prefix}{k}", "<an unknown key>",
                  f"one of {', '.join(allowed)}" + (f" (did you mean {close[0]}?)" if close else ""))


def _in_range(path: str, key: str, found, x: float, spec: VaryKey) -> None:
    if not spec.lo <= x <= spec.hi:
        _fail(path, key, found, f"values from {spec.lo:g} to {spec.hi:g} ({spec.unit})")
    if spec.integer and x != int(x):
        _fail(path, key, found, f"whole numbers ({spec.unit})")


def _parse_distribution(path: str, name: str, value) -> Distribution:
    key, spec = f"vary.{name}", VARY_KEYS[name]
    if _is_number(value):
        _in_range(path, key, value, float(value), spec)
        return Fixed(float(value))
    shapes = "a number, {uniform = [a, b]}, {normal = [mu, sigma]} or {grid = [v, ..]}"
    if not isinstance(value, dict) or len(value) != 1:
        _fail(path, key, value, shapes)
    (kind, args), = value.items()
    if kind not in ("uniform", "normal", "grid"):
        _check_keys(path, value, f"{key}.", ("uniform", "normal", "grid"))
    k = f"{key}.{kind}"
    if not isinstance(args, list) or not args or not all(_is_number(a) for a in args):
        _fail(path, k, args, "a list of numbers" + ("" if kind == "grid" else " [a, b]"))
    if kind == "grid":
        for a in args:
            _in_range(path, k, args, float(a), spec)
        return Grid(tuple(float(a) for a in args))
    if len(args) != 2:
        _fail(path, k, args, "two numbers " + ("[a, b]" if kind == "uniform" else "[mu, sigma]"))
    a, b = float(args[0]), float(args[1])
    # an integer key is drawn then rounded: its bounds are checked as they will be rounded
    check = lambda x: _in_range(path, k, args, float(round(x)) if spec.integer else x, spec)  # noqa: E731
    if kind == "uniform":
        if a > b:
            _fail(path, k, args, "[a, b] with a <= b")
        check(a), check(b)
        return Uniform(a, b)
    if b < 0:
        _fail(path, k, args, "[mu, sigma] with sigma >= 0")
    check(a)
    return Normal(a, b)


def _resolve_scenario(path: str, base: Path, i: int, item) -> Scenario:
    key = f"scenarios[{i}]"
    if not isinstance(item, str) or not item.strip():
        _fail(path, key, item, "a shipped scenario's name (e.g. \"lab-deck\") or a path to a scenario TOML")
    if "/" in item or item.endswith(".toml"):
        p = Path(item) if Path(item).is_absolute() else base / item
    else:
        p = scenarios_dir() / f"{item}.toml"
        if not p.is_file():
            names = sorted(x.stem for x in scenarios_dir().glob("*.toml"))
            _fail(path, key, item, f"a shipped scenario ({', '.join(names)}) or a path to a scenario TOML")
    if not p.is_file():
        _fail(path, key, item, f"a scenario file ({p} does not exist)")
    try:
        return load_scenario(p)
    except ScenarioError as exc:
        raise CampaignError(f"{path}: {key}: {exc}") from None


def campaign_from_dict(data: dict, source: str = "<memory>", base_dir: Path | None = None) -> CampaignSpec:
    """A checked spec from the TOML's data (``base_dir``: where relative scenario paths start)."""
    path = source
    base = base_dir if base_dir is not None else Path(".")
    _check_keys(path, data, "", TOP_KEYS)
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        _fail(path, "name", name, "a non-empty string")
    if "scenarios" not in data:
        _fail(path, "scenarios", "<missing>", "a list of scenario names or paths, e.g. [\"lab-deck\"]")
    items = data["scenarios"]
    if isinstance(items, str):
        items = [items]
    if not isinstance(items, list) or not items:
        _fail(path, "scenarios", data["scenarios"], "a non-empty list of scenario names or paths")
    scenarios = tuple(_resolve_scenario(path, base, i, it) for i, it in enumerate(items))
    count = data.get("count", "<missing>")
    if not (isinstance(count, int) and not isinstance(count, bool) and 1 <= count <= MAX_COUNT):
        _fail(path, "count", count, f"a whole number of cases from 1 to {MAX_COUNT}")
    seed = data.get("seed", "<missing>")
    if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 2 ** 63):
        _fail(path, "seed", seed, "a whole number >= 0")
    vary_raw = data.get("vary", {})
    if not isinstance(vary_raw, dict):
        _fail(path, "vary", vary_raw, "a table")
    _check_keys(path, vary_raw, "vary.", tuple(VARY_KEYS))
    vary = tuple((k, _parse_distribution(path, k, vary_raw[k]) if k in vary_raw else Fixed(float(s.default)))
                 for k, s in VARY_KEYS.items())
    fp = hashlib.sha256(json.dumps({"scenarios": [repr(s.vehicle) + repr(s.start) + repr(s.platform) + repr(s.planner)
                                                  + repr(s.obstacles) for s in scenarios],
                                    "seed": seed, "vary": repr(vary)}, sort_keys=True).encode()).hexdigest()[:16]
    return CampaignSpec(name, scenarios, int(count), int(seed), vary, source, fp)


def load_campaign(path: str | Path) -> CampaignSpec:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CampaignError(f"{p}: no such file, expected a campaign spec TOML") from None
    except IsADirectoryError:
        raise CampaignError(f"{p}: is a folder, expected a campaign spec TOML") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{p}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{p}: not valid TOML ({exc})") from None
    return campaign_from_dict(data, str(p), p.parent)


def campaigns_dir() -> Path:
    """The campaign specs shipped with the project: package data of ``campaign`` (in a checkout,
    also reached as ``campaigns/``), so an installed wheel has them too."""
    import importlib.resources
    return Path(str(importlib.resources.files("campaign").joinpath("campaigns")))


# ---------------------------------------------------------------- the cases

def deck_period_s(scenario: Scenario, longest_s: float = 600.0) -> float:
    """The deck motion's period: the shortest whole number of its longest term's periods that is a
    whole number of every term's period (within 1e-6 of a cycle per second of period), up to
    ``longest_s``; beyond that (incommensurate terms) the longest term's period. 0: a still deck."""
    omegas = [t.omega_radps for d in PLATFORM_DOFS for t in scenario.platform.terms(d) if t.omega_radps > 0]
    if not omegas:
        return 0.0
    base = 2.0 * math.pi / min(omegas)
    k = 1
    while k * base <= longest_s:
        T = k * base
        if all(abs(w * T / (2 * math.pi) - round(w * T / (2 * math.pi))) < 1e-6 * T for w in omegas):
            return T
        k += 1
    return base


def grid_axes(spec: CampaignSpec) -> list[tuple[str, int]]:
    """(axis, size) of the walked axes: the scenarios first, then the grid keys."""
    axes = [("scenario", len(spec.scenarios))]
    axes += [(k, len(d.values)) for k, d in spec.vary if isinstance(d, Grid)]
    return axes


def _draw(dist: Distribution, rng: np.random.Generator, key: VaryKey) -> float:
    if isinstance(dist, Fixed):
        return dist.value
    if isinstance(dist, Uniform):
        return float(rng.uniform(dist.lo, dist.hi))
    return float(np.clip(rng.normal(dist.mu, dist.sigma), key.lo, key.hi))


def case_spec(spec: CampaignSpec, index: int) -> CaseSpec:
    """Case ``index`` of the campaign (any index >= 0; the count only says how many are run)."""
    if index < 0:
        raise ValueError(f"case index {index}: expected >= 0")
    rest = index
    walked: dict[str, int] = {}
    for axis, size in grid_axes(spec):
        walked[axis] = rest % size
        rest //= size
    values = {}
    for k, dist in spec.vary:
        key = VARY_KEYS[k]
        if isinstance(dist, Grid):
            x = dist.values[walked[k]]
        else:
            rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(index, key.stream)))
            x = _draw(dist, rng, key)
        values[k] = int(round(x)) if key.integer else float(x)
    sc = spec.scenarios[walked["scenario"]]
    flight_seed = int(np.random.SeedSequence(spec.seed, spawn_key=(index, FLIGHT_STREAM)).generate_state(1)[0])
    inputs = CaseInputs(index=index, scenario=sc.name, deck_shift_s=values["deck_phase"] * deck_period_s(sc),
                        flight_seed=flight_seed, **values)
    return CaseSpec(inputs, sc)
