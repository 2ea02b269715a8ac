"""Fit the parametric walk of :mod:`mocapfilter.skeleton.gait` to the CMU walks; prints the literals to paste.

    .venv/bin/python bench/fit_gait.py [--cmu ../shared/data/cmu]

Per trial (07_01..07_12, 35_01, 35_10, all 120 fps): ASF/AMC -> BVH channels (amc_to_bvh), world
rotations by forward kinematics, then the local rotations of the model's smaller skeleton (merged
bones take the world rotation of their last bone), as ZXY channels. The heading (walk direction)
is removed from the root. The gait phase comes from the left thigh's forward swing: period by
autocorrelation, one peak per cycle, phase linear between peaks. Each channel's mean + 3 harmonics
are fitted by least squares over phase, then averaged over trials. Root translations are scaled
to the model's leg length, so the walk fits the averaged skeleton.

The table at the end compares the model's elbows (from its forward kinematics, as any BVH reader
would see them) with the data's (rx of lradius/rradius).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from mocapfilter.skeleton.amc import read_amc  # noqa: E402
from mocapfilter.skeleton.angles import elbows_from_amc  # noqa: E402
from mocapfilter.skeleton.asf import AsfSkeleton, read_asf  # noqa: E402
from mocapfilter.skeleton.bvh import Bvh, elbows_from_bvh  # noqa: E402
from mocapfilter.skeleton.convert import amc_to_bvh  # noqa: E402
from mocapfilter.skeleton.gait import HARMONICS, GaitModel, Joint, harmonics, model_bvh  # noqa: E402
from mocapfilter.skeleton.rotations import axis_rotation, euler_to_matrix, matrix_to_euler  # noqa: E402

TRIALS = {"07": [f"07_{k:02d}" for k in range(1, 13)], "35": ["35_01", "35_10"]}
FPS = 120.0
CM_PER_UNIT = 2.54 / 0.45  # ASF 'length 0.45': a length unit is 1/0.45 inch

Plan = dict[str, tuple[str | None, tuple[str, ...], str, tuple[str, ...]]]


def _arm(s: str) -> Plan:
    return {f"{s}clavicle": ("thorax", ("thorax",), f"{s}clavicle", ()),
            f"{s}humerus": (f"{s}clavicle", (f"{s}clavicle",), f"{s}humerus", ()),
            f"{s}radius": (f"{s}humerus", (f"{s}humerus",), f"{s}radius", ()),
            f"{s}wrist": (f"{s}radius", (f"{s}radius",), f"{s}wrist", (f"{s}wrist", f"{s}hand"))}


def _leg(s: str) -> Plan:
    return {f"{s}femur": ("root", (f"{s}hipjoint",), f"{s}femur", ()),
            f"{s}tibia": (f"{s}femur", (f"{s}femur",), f"{s}tibia", ()),
            f"{s}foot": (f"{s}tibia", (f"{s}tibia",), f"{s}foot", (f"{s}foot", f"{s}toes"))}


# model joint -> (parent, CMU bones whose vectors sum to its OFFSET, CMU bone whose world rotation
# it takes, bones summed for its End Site); BVH file order, parents first.
PLAN: Plan = {
    "root": (None, (), "root", ()),
    "lowerback": ("root", (), "upperback", ()),
    "thorax": ("lowerback", ("lowerback", "upperback"), "thorax", ()),
    "neck": ("thorax", ("thorax",), "upperneck", ()),
    "head": ("neck", ("lowerneck", "upperneck"), "head", ("head",)),
    **_arm("l"), **_arm("r"), **_leg("l"), **_leg("r"),
}
LEG = ("lhipjoint", "lfemur", "ltibia")  # its height span sets the scale of root translations


def bone_vector(skeleton: AsfSkeleton, names: tuple[str, ...]) -> np.ndarray:
    """Sum of bones' rest vectors, cm."""
    return sum((skeleton.bones[b].direction * skeleton.bones[b].length for b in names),
               np.zeros(3)) * CM_PER_UNIT


def fitted_skeleton(skeletons: list[AsfSkeleton]) -> tuple[Joint, ...]:
    """The model's joints: offsets averaged over subjects, left/right mirrored to one figure."""

    def average(names: tuple[str, ...]) -> np.ndarray:
        return np.mean([bone_vector(s, names) for s in skeletons], axis=0)

    raw = {j: (average(PLAN[j][1]), average(PLAN[j][3]) if PLAN[j][3] else None) for j in PLAN}
    mirror = np.array([-1.0, 1.0, 1.0])

    def symmetric(joint: str, k: int) -> tuple[float, float, float] | None:
        value = raw[joint][k]
        other = {"l": "r", "r": "l"}.get(joint[0], "") + joint[1:]
        if value is not None and other in PLAN:
            value = (value + mirror * raw[other][k]) / 2.0
        return None if value is None else tuple(round(float(v), 1) + 0.0 for v in value)

    return tuple((j, PLAN[j][0], symmetric(j, 0), symmetric(j, 1)) for j in PLAN)  # type: ignore


def local_matrices(bvh: Bvh, joint: str) -> np.ndarray:
    """``(n, 3, 3)`` local rotation of a joint from its BVH channels (listed order multiplies)."""
    channels = bvh.joints[joint].channels
    rot = [c for c in channels if c.endswith("rotation")]
    values = np.column_stack([bvh.channel(joint, c) for c in rot])
    order = "".join(c[0] for c in rot)
    return euler_to_matrix(np.radians(values[:, ::-1]), order[::-1])


def world_rotations(bvh: Bvh) -> dict[str, np.ndarray]:
    world: dict[str, np.ndarray] = {}
    for name, joint in bvh.joints.items():  # amc_to_bvh lists parents first
        local = local_matrices(bvh, name)
        world[name] = local if joint.parent is None else world[joint.parent] @ local
    return world


def zxy(rotation: np.ndarray) -> np.ndarray:
    """ZXY channel values (deg) of ``R = Rz @ Rx @ Ry``, unwrapped over frames."""
    return np.degrees(np.unwrap(matrix_to_euler(rotation, "YXZ")[:, ::-1], axis=0))


def trial_channels(skeleton: AsfSkeleton, bvh: Bvh, scale: float) -> dict[str, np.ndarray]:
    """Model channels ``(n, k)`` of one trial: heading removed, translations in model cm."""
    world = world_rotations(bvh)
    position = np.column_stack([bvh.channel("root", f"{a}position") for a in "XYZ"]) * CM_PER_UNIT
    t = np.arange(len(bvh)) / FPS
    slope = np.polyfit(t, position[:, [0, 2]], 1)[0]
    heading = axis_rotation("Y", -np.arctan2(slope[0], slope[1]))  # walk direction -> +Z
    position = (position - position[0] * [1, 0, 1]) @ heading.T * scale
    out: dict[str, np.ndarray] = {}
    for joint, (parent, _, source, _) in PLAN.items():
        if parent is None:
            out[joint] = np.column_stack([position, zxy(heading @ world[source])])
        else:
            out[joint] = zxy(np.swapaxes(world[PLAN[parent][2]], 1, 2) @ world[source])
    return out


def thigh_swing(channels: dict[str, np.ndarray], femur: np.ndarray) -> np.ndarray:
    """Forward swing (deg) of the left thigh relative to the pelvis: the phase reference."""
    z, x, y = np.radians(channels["lfemur"]).T
    rot = euler_to_matrix(np.stack([y, x, z], axis=-1), "YXZ")
    v = rot @ femur
    return np.degrees(np.arctan2(v[:, 2], -v[:, 1]))


def autocorrelation_period(signal: np.ndarray, fps: float, low: float = 0.6,
                           high: float = 1.8) -> float:
    """The lag (s) in ``[low, high]`` where the signal best correlates with itself (Pearson, so
    short overlaps at long lags are not penalised), refined parabolically."""
    x = np.asarray(signal, dtype=float)
    lags = np.arange(int(low * fps), min(int(high * fps), len(x) - int(0.5 * fps)) + 1)
    r = np.array([np.corrcoef(x[:-lag], x[lag:])[0, 1] for lag in lags])
    k = int(np.argmax(r))
    if 0 < k < len(r) - 1 and (curve := r[k - 1] - 2 * r[k] + r[k + 1]) < 0:
        return float((lags[k] + 0.5 * (r[k - 1] - r[k + 1]) / curve) / fps)
    return float(lags[k] / fps)


def gait_phase(swing: np.ndarray, fps: float) -> tuple[np.ndarray, float]:
    """Phase (cycles, 0 at each forward-swing peak) of every frame, and the median period (s)."""
    period = autocorrelation_period(swing, fps)
    half = int(0.4 * period * fps)
    peaks = [i for i in range(len(swing))
             if swing[i] == swing[max(0, i - half):i + half + 1].max()
             and half <= i < len(swing) - 2]
    times = []
    for i in peaks:  # parabolic refinement
        a, b, c = swing[i - 1], swing[i], swing[i + 1]
        times.append(i + 0.5 * (a - c) / (a - 2 * b + c) if a - 2 * b + c else i)
    times = np.array(times) / fps
    if len(times) >= 2:
        period = float(np.median(np.diff(times)))
    t = np.arange(len(swing)) / fps
    knots = np.concatenate([[times[0] - period * 10], times, [times[-1] + period * 10]])
    cycles = np.concatenate([[-10.0], np.arange(len(times), dtype=float), [len(times) + 9.0]])
    return np.interp(t, knots, cycles), period


def fit_trial(channels: dict[str, np.ndarray], phase: np.ndarray
              ) -> tuple[dict[str, np.ndarray], float]:
    """Least-squares mean + harmonics of every channel (rows of ``(k, 7)``); root Zposition also
    gets a stride term (cm per cycle), returned apart."""
    basis = harmonics(phase)
    out = {}
    for joint, values in channels.items():
        out[joint] = np.linalg.lstsq(basis, values, rcond=None)[0].T
    z = np.linalg.lstsq(np.column_stack([basis, phase]), channels["root"][:, 2], rcond=None)[0]
    out["root"][2], stride = z[:-1], float(z[-1])
    out["root"][[0, 2], 0] = 0.0  # lateral and forward offsets are arbitrary
    for joint, rows in out.items():  # rotation means into [-180, 180)
        angles = rows[3:] if joint == "root" else rows
        angles[:, 0] = (angles[:, 0] + 180.0) % 360.0 - 180.0
    return out, stride


def average(fits: list[np.ndarray]) -> np.ndarray:
    """Trials' ``(k, 7)`` coefficients -> one: means averaged; each harmonic gets the trials' mean
    magnitude at their mean direction. (A plain mean would shrink the swing wherever trials
    differ a little in timing: the elbows came out ~4 deg short of the trials' range.)"""
    fits = np.asarray(fits)
    out = fits.mean(axis=0)
    z = fits[..., 1::2] + 1j * fits[..., 2::2]  # (trials, k, HARMONICS)
    mean = np.abs(z).mean(axis=0) * np.exp(1j * np.angle(z.sum(axis=0)))
    out[:, 1::2], out[:, 2::2] = mean.real, mean.imag
    return out


def literal(skeleton: tuple[Joint, ...], model: GaitModel) -> str:
    """The Python text to paste into skeleton/gait.py."""
    def q(value: object) -> str:
        return "None" if value is None else f'"{value}"' if isinstance(value, str) else repr(value)

    lines = ["SKELETON: tuple[Joint, ...] = ("]
    lines += [f"    ({q(name)}, {q(parent)}, {q(offset)}, {q(end)})," for name, parent, offset, end
              in skeleton]
    lines += [")", "", "# Fitted by bench/fit_gait.py on CMU 07_01..07_12, 35_01, 35_10 (120 fps "
              "walks); paste its output.",
              f"GAIT_COEFFICIENTS = GaitModel(period={model.period!r}, speed={model.speed!r}, "
              "channels={"]
    for joint, rows in model.channels.items():
        lines.append(f'    "{joint}": (')
        lines += ["        (" + ", ".join(f"{v:.2f}" for v in row) + ")," for row in rows]
        lines.append("    ),")
    lines.append("})")
    return "\n".join(lines)


def stats(values: np.ndarray, fps: float) -> tuple[float, float, float, float]:
    return (float(np.mean(values)), float(np.min(values)), float(np.max(values)),
            autocorrelation_period(values, fps))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cmu", type=Path, default=ROOT.parent / "shared" / "data" / "cmu")
    args = parser.parse_args()
    skeletons = {s: read_asf(args.cmu / s / f"{s}.asf") for s in TRIALS}
    model_skeleton = fitted_skeleton(list(skeletons.values()))
    offsets = {name: np.array(offset) for name, _, offset, _ in model_skeleton}
    model_leg = -sum(offsets[j][1] for j in ("lfemur", "ltibia", "lfoot"))
    trials = []
    for subject, names in TRIALS.items():
        skeleton = skeletons[subject]
        scale = model_leg / -bone_vector(skeleton, LEG)[1]
        for name in names:
            motion = read_amc(args.cmu / subject / f"{name}.amc", skeleton)
            channels = trial_channels(skeleton, amc_to_bvh(skeleton, motion, FPS), scale)
            phase, period = gait_phase(thigh_swing(channels, offsets["ltibia"]), FPS)
            coefficients, stride = fit_trial(channels, phase)
            trials.append((name, phase, period, stride, coefficients,
                           elbows_from_amc(motion, skeleton)))
    period = float(np.mean([t[2] for t in trials]))
    speed = float(np.mean([t[3] / t[2] for t in trials]))
    model = GaitModel(round(period, 3), round(speed, 1), {
        joint: tuple(tuple(round(float(v), 2) + 0.0 for v in row)
                     for row in average([t[4][joint] for t in trials]))
        for joint in PLAN})
    print(literal(model_skeleton, model))
    print(f"\n# {len(trials)} trials; period per trial (s): "
          + " ".join(f"{t[2]:.3f}" for t in trials)
          + "\n# stride per trial (cm): " + " ".join(f"{t[3]:.1f}" for t in trials))

    header = (f"{'trial':<7} {'side':<5} | {'data mean':>9} {'min':>6} {'max':>6} {'period':>6} | "
              f"{'model mean':>10} {'min':>6} {'max':>6} {'period':>6} | {'RMSE':>5}")
    print("\n" + header + "\n" + "-" * len(header))
    pooled: dict[str, list] = {"left": [], "right": []}
    for name, phase, _, _, _, data in trials:
        fitted = elbows_from_bvh(model_bvh(phase, FPS, model, skeleton=model_skeleton))
        for side in ("left", "right"):
            d, m = data[side], fitted[side]
            rmse = float(np.sqrt(np.mean((d - m) ** 2)))
            ds, ms = stats(d, FPS), stats(m, FPS)
            pooled[side].append((ds, ms, rmse))
            print(f"{name:<7} {side:<5} | {ds[0]:9.1f} {ds[1]:6.1f} {ds[2]:6.1f} {ds[3]:6.3f} | "
                  f"{ms[0]:10.1f} {ms[1]:6.1f} {ms[2]:6.1f} {ms[3]:6.3f} | {rmse:5.1f}")
    print("-" * len(header))
    for side, rows in pooled.items():
        d = np.mean([r[0] for r in rows], axis=0)
        m = np.mean([r[1] for r in rows], axis=0)
        print(f"{'mean':<7} {side:<5} | {d[0]:9.1f} {d[1]:6.1f} {d[2]:6.1f} {d[3]:6.3f} | "
              f"{m[0]:10.1f} {m[1]:6.1f} {m[2]:6.1f} {m[3]:6.3f} | "
              f"{np.mean([r[2] for r in rows]):5.1f}")
    cycle = np.linspace(0.0, 1.0, 120, endpoint=False)
    one = elbows_from_bvh(model_bvh(cycle, FPS, model, skeleton=model_skeleton))
    print(f"\nmodel cycle (no variation): period {model.period:.3f} s, speed {model.speed:.1f} "
          f"cm/s; elbow left {one['left'].min():.1f}..{one['left'].max():.1f} deg, right "
          f"{one['right'].min():.1f}..{one['right'].max():.1f} deg; harmonics {HARMONICS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
