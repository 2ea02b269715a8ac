"""BVH (Biovision Hierarchy) reader, writer, forward kinematics and elbow angles.

Reading follows :mod:`mocapfilter.skeleton.amc`: the HIERARCHY is parsed token by token (it is small), and the
MOTION block, which is most of the file, goes through one vectorised numpy pass that only accepts
input it proves well-formed; anything else is re-read line by line, which raises
:class:`MocapFormatError` with the exact line. Both paths give identical values.

Writing uses ``repr`` for every float, so write -> read is lossless.

Convention (as most tools read BVH): a joint's local rotation is the product of its rotation
channels in the listed order (``Zrotation Xrotation Yrotation`` gives ``R = Rz @ Rx @ Ry``), its
origin is ``parent_origin + parent_world_R @ (OFFSET + translation channels)``, and its world
rotation is ``parent_world_R @ local_R``. Angles are in degrees.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.angles import SIDES, flexion_from_positions
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.numbers import parse_float, parse_floats, parse_int
from mocapfilter.skeleton.resample import check_fps

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANONICAL = {name.lower(): name for name in CHANNEL_NAMES}
_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_FRAMES = re.compile(r"frames\s*:\s*(.*)", re.IGNORECASE)
_FRAME_TIME = re.compile(r"frame\s+time\s*:\s*(.*)", re.IGNORECASE)
_NON_FINITE = {"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"}
_MAX_EMPTY_FRAMES = 10**9  # cap on 'Frames:' for a file with no channels (no lines to count)
# Bytes a well-formed frame block may hold: digits, sign, point, exponent, blanks and newlines.
_NUMBER_BYTES = np.zeros(256, dtype=bool)
_NUMBER_BYTES[list(b"0123456789+-.eE \t\r\n")] = True


@dataclass
class BvhJoint:
    """One joint of the hierarchy; ``offset`` is from the parent's origin, in the parent's frame."""

    name: str
    offset: np.ndarray  # (3,)
    channels: tuple[str, ...] = ()  # e.g. ("Zrotation", "Xrotation", "Yrotation")
    children: list[str] = field(default_factory=list)
    end_site: np.ndarray | None = None  # offset of an End Site child, if any
    parent: str | None = None


@dataclass
class Bvh:
    """A BVH file: joints in file order (their channels are the motion columns, in that order)."""

    joints: dict[str, BvhJoint]
    root: str
    frame_time: float  # seconds; NaN only on an error's ``partial`` when it was not read
    motion: np.ndarray  # (n_frames, n_channels), degrees and file length units
    path: str | None = None
    frame_lines: np.ndarray | None = None  # (n_frames,) 0-based line of each frame in the text read

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def __len__(self) -> int:
        return int(self.motion.shape[0])

    @property
    def n_channels(self) -> int:
        return sum(len(j.channels) for j in self.joints.values())

    def channel_index(self, joint: str) -> slice:
        """The motion columns of ``joint`` (a slice, possibly empty)."""
        start = 0
        for name, j in self.joints.items():
            if name == joint:
                return slice(start, start + len(j.channels))
            start += len(j.channels)
        raise KeyError(f"no joint {joint!r} in the BVH")

    def channel(self, joint: str, channel: str) -> np.ndarray:
        """One channel's values ``(n,)``, e.g. ``bvh.channel("lradius", "Xrotation")``."""
        cols = self.channel_index(joint)
        return self.motion[:, cols.start + self.joints[joint].channels.index(channel)]


# --------------------------------------------------------------------------------------- reading


def read_bvh(path: str | Path) -> Bvh:
    """Read a BVH file; any problem raises :class:`MocapFormatError` naming the file and line."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise MocapFormatError(path, None, f"not UTF-8 text ({exc.reason})") from None
    return parse_bvh(text, path)


def parse_bvh(text: str, path: str | Path | None = None) -> Bvh:
    """Parse BVH text (see :func:`read_bvh`); on a bad MOTION block ``err.partial`` has the frames
    read before the bad line."""
    text = text.removeprefix("\ufeff")
    lines = text.split("\n")  # not splitlines(): line numbers must match what editors show
    tokens = _Tokens(lines, path)
    joints, root = _parse_hierarchy(tokens)
    where = str(path) if path is not None else None
    result = Bvh(joints, root, math.nan, np.zeros((0, _count(joints))), where)
    try:
        _parse_motion(lines, tokens.line_index + 1, _labels(joints), path, result)
    except MocapFormatError as err:
        if isinstance(err.partial, np.ndarray):
            result.motion = err.partial
        err.partial = result
        raise
    return result


def _count(joints: dict[str, BvhJoint]) -> int:
    return sum(len(j.channels) for j in joints.values())


def _labels(joints: dict[str, BvhJoint]) -> list[str]:
    """'joint channel' for every motion column, for error messages."""
    return [f"{name} {c}" for name, j in joints.items() for c in j.channels]


class _Tokens:
    """Hierarchy tokens with their line numbers; braces are tokens even when written ``Hips{``."""

    def __init__(self, lines: list[str], path: str | Path | None) -> None:
        self.lines, self.path = lines, path
        self.line_index = -1  # index into lines of the current line
        self.queue: list[str] = []

    @property
    def line(self) -> int:
        """1-based number of the line the last token came from."""
        return self.line_index + 1

    def error(self, message: str, line: int | None = None) -> MocapFormatError:
        return MocapFormatError(self.path, self.line if line is None else line, message)

    def next(self) -> str | None:
        """The next token, or None at the end of the file."""
        while not self.queue:
            if self.line_index + 1 >= len(self.lines):
                return None
            self.line_index += 1
            self.queue = _TOKEN.findall(self.lines[self.line_index])
        return self.queue.pop(0)

    def words(self) -> list[str]:
        """The remaining non-brace tokens of the current line (consumed)."""
        out = []
        while self.queue and self.queue[0] not in "{}":
            out.append(self.queue.pop(0))
        return out

    def rest_is_empty(self) -> bool:
        return not self.queue


@dataclass
class _Open:
    """A block being read: a joint, or the End Site of ``name`` (``end`` True)."""

    name: str
    end: bool
    line: int
    offset: np.ndarray | None = None
    channels: tuple[str, ...] | None = None


def _parse_hierarchy(tokens: _Tokens) -> tuple[dict[str, BvhJoint], str]:
    """Read HIERARCHY up to and including the MOTION keyword; an explicit stack, so no recursion
    limit on deep (or maliciously nested) files."""
    first = tokens.next()
    if first is None:
        raise MocapFormatError(tokens.path, 1, "empty file: expected HIERARCHY")
    if first.upper() != "HIERARCHY" or not tokens.rest_is_empty():
        raise tokens.error(f"expected HIERARCHY on a line of its own, got {_show(first)}")
    joints: dict[str, BvhJoint] = {}
    stack: list[_Open] = []
    root: str | None = None
    while True:
        tok = tokens.next()
        if tok is None:
            raise _ended(tokens, stack, root)
        key = tok.upper()
        if not stack and root is not None and key != "MOTION":
            raise _after_root(tokens, tok)
        if key in ("ROOT", "JOINT"):
            root = _open_joint(tokens, key, stack, joints, root)
        elif key == "END":
            _open_end_site(tokens, stack, joints)
        elif key == "OFFSET":
            _read_offset(tokens, stack)
        elif key == "CHANNELS":
            _read_channels(tokens, stack)
        elif tok == "}":
            _close(tokens, stack, joints)
        elif key == "MOTION":
            if stack:
                raise tokens.error(f"unbalanced braces: MOTION reached with {len(stack)} block(s) "
                                   f"still open (expected '}}' to close {stack[-1].name!r})")
            if root is None:
                raise tokens.error("expected ROOT before MOTION")
            if not tokens.rest_is_empty():
                raise tokens.error("expected MOTION on a line of its own")
            assert root is not None
            return joints, root
        elif tok == "{":
            raise tokens.error("unbalanced braces: '{' that opens no ROOT, JOINT or End Site")
        else:
            raise tokens.error(f"expected OFFSET, CHANNELS, JOINT, End Site or '}}', got {_show(tok)}"
                               if stack else f"expected ROOT, got {_show(tok)}")


def _show(token: str) -> str:
    return repr(token if len(token) <= 40 else token[:37] + "...")


def _ended(tokens: _Tokens, stack: list[_Open], root: str | None) -> MocapFormatError:
    last = len(tokens.lines)
    if stack:
        return MocapFormatError(tokens.path, last, f"file ended inside HIERARCHY with {len(stack)} "
                                f"block(s) open (truncated file? expected '}}')")
    if root is None:
        return MocapFormatError(tokens.path, last, "file ended: expected ROOT (truncated file?)")
    return MocapFormatError(tokens.path, last, "missing MOTION section (truncated file?)")


def _after_root(tokens: _Tokens, tok: str) -> MocapFormatError:
    if tok == "}":
        return tokens.error("unbalanced braces: '}' after the ROOT block was closed")
    if tok.upper() == "ROOT":
        return tokens.error("a second ROOT: only one skeleton per file is supported")
    return tokens.error(f"expected MOTION after the hierarchy, got {_show(tok)}")


def _expect_brace(tokens: _Tokens, what: str) -> None:
    tok = tokens.next()
    if tok != "{":
        raise tokens.error(f"expected '{{' after {what}, got "
                           + ("end of file (truncated file?)" if tok is None else _show(tok)))


def _open_joint(tokens: _Tokens, key: str, stack: list[_Open], joints: dict[str, BvhJoint],
                root: str | None) -> str | None:
    if key == "ROOT" and (root is not None or stack):
        raise tokens.error("a second ROOT: only one skeleton per file is supported")
    if key == "JOINT" and not stack:
        raise tokens.error("JOINT outside a ROOT block")
    if stack and stack[-1].end:
        raise tokens.error("an End Site block may only hold an OFFSET")
    line = tokens.line
    words = tokens.words()
    if not words:
        raise tokens.error(f"expected a joint name after {key}")
    name = " ".join(words)
    if name in joints or name.endswith("/end"):
        raise tokens.error(f"duplicate joint name {name!r}" if name in joints
                           else f"joint name {name!r} may not end in '/end'")
    _expect_brace(tokens, f"{key} {name}")
    parent = stack[-1].name if stack else None
    joints[name] = BvhJoint(name, np.zeros(3), (), [], None, parent)
    if parent is not None:
        joints[parent].children.append(name)
    stack.append(_Open(name, False, line))
    return name if key == "ROOT" else root


def _open_end_site(tokens: _Tokens, stack: list[_Open], joints: dict[str, BvhJoint]) -> None:
    words = tokens.words()
    if [w.upper() for w in words] != ["SITE"]:
        raise tokens.error("expected 'End Site'")
    if not stack or stack[-1].end:
        raise tokens.error("End Site outside a joint" if not stack
                           else "an End Site block may only hold an OFFSET")
    if joints[stack[-1].name].end_site is not None:
        raise tokens.error(f"joint {stack[-1].name!r} has a second End Site")
    line = tokens.line
    _expect_brace(tokens, "End Site")
    stack.append(_Open(stack[-1].name, True, line))


def _read_offset(tokens: _Tokens, stack: list[_Open]) -> None:
    if not stack:
        raise tokens.error("OFFSET outside a ROOT block")
    if stack[-1].offset is not None:
        raise tokens.error("a second OFFSET in the same block")
    where = f"End Site of {stack[-1].name}" if stack[-1].end else stack[-1].name
    values = parse_floats(tokens.words(), tokens.path, tokens.line, f"OFFSET of {where}", 3)
    stack[-1].offset = np.array(values)


def _read_channels(tokens: _Tokens, stack: list[_Open]) -> None:
    if not stack or stack[-1].end:
        raise tokens.error("CHANNELS outside a joint" if not stack
                           else "an End Site block may only hold an OFFSET")
    if stack[-1].channels is not None:
        raise tokens.error("a second CHANNELS in the same joint")
    words = tokens.words()
    if not words:
        raise tokens.error("expected a channel count after CHANNELS")
    count = parse_int(words[0], tokens.path, tokens.line, "the CHANNELS count")
    names = words[1:]
    if count < 0 or count != len(names):
        raise tokens.error(f"CHANNELS says {count} but lists {len(names)} channel name(s)")
    canonical = []
    for name in names:
        if name.lower() not in _CANONICAL:
            raise tokens.error(f"unknown channel {_show(name)}; expected one of "
                               + ", ".join(CHANNEL_NAMES))
        canonical.append(_CANONICAL[name.lower()])
    if len(set(canonical)) != len(canonical):
        raise tokens.error(f"a channel is listed twice in {' '.join(names)}")
    stack[-1].channels = tuple(canonical)


def _close(tokens: _Tokens, stack: list[_Open], joints: dict[str, BvhJoint]) -> None:
    if not stack:
        raise tokens.error("unbalanced braces: '}' with no open block")
    block = stack.pop()
    if block.offset is None:
        what = f"the End Site of {block.name!r}" if block.end else f"joint {block.name!r}"
        raise tokens.error(f"expected an OFFSET in {what} (opened at line {block.line})")
    joint = joints[block.name]
    if block.end:
        joint.end_site = block.offset
    else:
        joint.offset = block.offset
        joint.channels = block.channels or ()


def _header(lines: list[str], start: int, pattern: re.Pattern[str], what: str,
            path: str | Path | None) -> tuple[str, int]:
    """The value of the next non-blank line, which must be ``what``; returns (value, line index)."""
    index = start
    while index < len(lines) and not lines[index].strip():
        index += 1
    if index >= len(lines):
        raise MocapFormatError(path, len(lines), f"file ended: expected '{what}' (truncated file?)")
    match = pattern.fullmatch(lines[index].strip())
    if match is None:
        raise MocapFormatError(path, index + 1,
                               f"expected '{what}', got {_show(lines[index].strip())}")
    return match.group(1).strip(), index


def _parse_motion(lines: list[str], start: int, labels: list[str], path: str | Path | None,
                  result: Bvh) -> None:
    """MOTION header and frames into ``result``, which keeps what was read when this raises
    (frame errors carry the complete frames before the bad line as an array in ``partial``)."""
    value, index = _header(lines, start, _FRAMES, "Frames: N", path)
    declared = parse_int(value, path, index + 1, "Frames")
    if declared < 0:
        raise MocapFormatError(path, index + 1, f"Frames must be >= 0, got {declared}")
    frames_line = index + 1
    value, index = _header(lines, index + 1, _FRAME_TIME, "Frame Time: t", path)
    frame_time = parse_float(value, path, index + 1, "Frame Time")
    if not frame_time > 0:
        raise MocapFormatError(path, index + 1, f"Frame Time must be a finite number > 0, got "
                               f"{value}")
    check_fps(1.0 / frame_time, path, index + 1, f"Frame Time {value}")
    result.frame_time = frame_time
    body = index + 1
    motion = _frames_fast(lines[body:], len(labels), declared)
    if motion is None:
        motion, result.frame_lines = _frames_slow(lines, body, labels, declared, frames_line, path)
    else:
        result.frame_lines = np.arange(body, body + len(motion))
    result.motion = motion


def _frames_fast(lines: list[str], width: int, declared: int) -> np.ndarray | None:
    """Every frame line at once, or None unless the block is proven well-formed: only number
    bytes, exactly ``width`` tokens on every line, ``declared`` lines, all values finite."""
    end = len(lines)
    while end and not lines[end - 1].strip():
        end -= 1
    if width == 0 or end != declared:
        return None
    if end == 0:
        return np.zeros((0, width))
    try:
        raw = "\n".join(lines[:end]).encode("ascii")
    except UnicodeEncodeError:
        return None
    buf = np.frombuffer(raw, dtype=np.uint8)
    if not np.all(_NUMBER_BYTES[buf]):
        return None
    starts = np.empty(end, dtype=np.int64)
    starts[0] = 0
    starts[1:] = np.flatnonzero(buf == 10) + 1
    white = (buf == 32) | (buf == 9) | (buf == 13) | (buf == 10)
    begins = ~white
    begins[1:] &= white[:-1]
    if np.any(np.add.reduceat(begins, starts, dtype=np.int64) != width):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            values = np.fromstring(raw, dtype=float, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    # One value per token, so no token such as '1-2' read as two numbers, none read as zero.
    if values.size != end * width or not np.all(np.isfinite(values)):
        return None
    return values.reshape(end, width)


def _frames_slow(lines: list[str], body: int, labels: list[str], declared: int,
                 frames_line: int, path: str | Path | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Line-by-line frame reader: blank lines allowed, exact error lines, ``partial`` on error.
    Returns the frames and the 0-based line index of each (None with no channels)."""
    width = len(labels)
    rows: list[list[float]] = []
    where: list[int] = []
    last = body  # 1-based number of the last frame line read (the Frame Time line before any)

    def fail(line: int, message: str) -> MocapFormatError:
        err = MocapFormatError(path, line, message)
        err.partial = np.array(rows, dtype=float).reshape(len(rows), width)
        return err

    nonblank = [i for i in range(body, len(lines)) if lines[i].strip()]
    for index in nonblank:
        number = index + 1
        parts = lines[index].split()
        if len(rows) == declared:
            raise fail(number, f"more frame lines than 'Frames: {declared}' (line {frames_line}) "
                       "declares")
        if len(parts) != width:
            hint = " (truncated file?)" if index == nonblank[-1] and len(parts) < width else ""
            raise fail(number, f"frame {len(rows) + 1}: expected {width} values (one per channel),"
                       f" got {len(parts)}{hint}")
        try:
            rows.append([_finite(t, path, number, len(rows) + 1, labels[k])
                         for k, t in enumerate(parts)])
        except MocapFormatError as exc:
            raise fail(number, exc.reason) from None
        where.append(index)
        last = number
    if len(rows) < declared and width > 0:
        raise fail(last + 1, f"file ended after {len(rows)} of the {declared} frames that "
                   f"'Frames:' (line {frames_line}) declares (truncated file?): expected a frame")
    if width == 0:
        if declared > _MAX_EMPTY_FRAMES:  # nothing to check it against, and numpy has limits
            raise fail(frames_line, f"'Frames: {declared}' is implausibly large")
        return np.zeros((declared, 0)), None
    return np.array(rows, dtype=float).reshape(len(rows), width), np.asarray(where, dtype=np.int64)


def _finite(token: str, path: str | Path | None, line: int, frame: int, label: str) -> float:
    """One frame value: a finite number (no NaN or inf, which BVH has no use for)."""
    what = f"frame {frame}, channel {label}"
    if token.lower() in _NON_FINITE:
        raise MocapFormatError(path, line, f"{what}: expected a finite number, got {token!r}")
    value = parse_float(token, path, line, what)
    if not math.isfinite(value):
        raise MocapFormatError(path, line, f"{what}: {token!r} overflows to infinity")
    return value


# --------------------------------------------------------------------------------------- writing


def _depth_first(bvh: Bvh) -> list[str]:
    """Joint names parent-before-child in the order a BVH file lists them."""
    out: list[str] = []
    stack = [bvh.root]
    while stack:
        name = stack.pop()
        if len(out) >= len(bvh.joints):  # a hand-built Bvh whose children lists repeat or loop
            raise ValueError("a joint is reached twice from the root (children lists repeat "
                             "a joint or form a cycle)")
        out.append(name)
        stack.extend(reversed(bvh.joints[name].children))
    return out


def _num(values: np.ndarray) -> str:
    return " ".join(map(repr, np.asarray(values, dtype=float).tolist()))


def format_bvh(bvh: Bvh) -> str:
    """BVH text with tab indentation; floats via ``repr``, so reading it back is lossless.

    Joints are written depth-first from the root (motion columns reordered to match) so that any
    joint dict order gives a valid file.
    """
    order = _depth_first(bvh)
    if len(order) != len(bvh.joints):
        raise ValueError("every joint must be reached from the root")
    if bvh.motion.shape != (len(bvh.motion), bvh.n_channels):
        raise ValueError(f"motion has {bvh.motion.shape[-1]} columns, the joints "
                         f"{bvh.n_channels} channels")
    if not np.all(np.isfinite(bvh.motion)):
        raise ValueError("motion holds NaN or inf, which BVH cannot carry")
    out = ["HIERARCHY"]
    _write_joints(bvh, out)
    out += ["MOTION", f"Frames: {len(bvh.motion)}", f"Frame Time: {float(bvh.frame_time)!r}"]
    columns = np.concatenate([np.arange(bvh.n_channels)[bvh.channel_index(n)] for n in order]
                             + [np.zeros(0, dtype=int)])
    out += [" ".join(map(repr, row)) for row in bvh.motion[:, columns].tolist()]
    return "\n".join(out) + "\n"


def _write_joints(bvh: Bvh, out: list[str]) -> None:
    """Hierarchy lines, iteratively (no recursion limit on deep skeletons)."""
    stack: list[tuple[str, str, int]] = [("joint", bvh.root, 0)]
    while stack:
        kind, name, depth = stack.pop()
        tab = "\t" * depth
        if kind == "close":
            out.append(tab + "}")
            continue
        joint = bvh.joints[name]
        if kind == "end":
            assert joint.end_site is not None
            out += [tab + "End Site", tab + "{", f"{tab}\tOFFSET {_num(joint.end_site)}",
                    tab + "}"]
            continue
        out += [f"{tab}{'ROOT' if depth == 0 else 'JOINT'} {name}", tab + "{",
                f"{tab}\tOFFSET {_num(joint.offset)}",
                f"{tab}\tCHANNELS {len(joint.channels)} {' '.join(joint.channels)}".rstrip()]
        stack.append(("close", name, depth))
        if joint.end_site is not None:
            stack.append(("end", name, depth + 1))
        stack.extend(("joint", child, depth + 1) for child in reversed(joint.children))


def write_bvh(bvh: Bvh, path: str | Path) -> None:
    """Write ``bvh`` as a BVH file."""
    Path(path).write_text(format_bvh(bvh), encoding="utf-8")


# ----------------------------------------------------------------------------- forward kinematics


def _local_transform(channels: tuple[str, ...], values: np.ndarray
                     ) -> tuple[np.ndarray | None, np.ndarray]:
    """(rotation ``(n, 3, 3)`` or None when the joint has no rotation channel, translation
    ``(n, 3)``) from one joint's channel values; rotations multiply in listed order."""
    n = values.shape[0]
    rot: np.ndarray | None = None
    trans = np.zeros((n, 3))
    for k, name in enumerate(channels):
        axis = name[0]
        if name.endswith("position"):
            trans[:, "XYZ".index(axis)] = values[:, k]
        else:
            r = _axis_matrices(axis, np.radians(values[:, k]))
            rot = r if rot is None else rot @ r
    return rot, trans


def _axis_matrices(axis: str, angle: np.ndarray) -> np.ndarray:
    """Same as :func:`mocapfilter.skeleton.rotations.axis_rotation` for ``(n,)`` angles, filled in place
    (several times faster there, and FK builds one per rotation channel per joint)."""
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros((len(angle), 3, 3))
    m[:, i, i] = 1.0
    m[:, j, j] = c
    m[:, k, k] = c
    m[:, j, k] = -s
    m[:, k, j] = s
    return m


def forward_kinematics_bvh(bvh: Bvh) -> dict[str, np.ndarray]:
    """World origin ``(n, 3)`` of every joint, plus ``"<joint>/end"`` for End Sites."""
    n = len(bvh.motion)
    positions: dict[str, np.ndarray] = {}
    world: dict[str, np.ndarray] = {}
    identity = np.broadcast_to(np.eye(3), (n, 3, 3))
    for name in _depth_first(bvh):
        joint = bvh.joints[name]
        rot, trans = _local_transform(joint.channels, bvh.motion[:, bvh.channel_index(name)])
        parent = joint.parent
        p_pos = positions[parent] if parent is not None else np.zeros((n, 3))
        p_rot = world[parent] if parent is not None else identity
        local = trans + np.asarray(joint.offset, dtype=float)
        positions[name] = p_pos + np.einsum("nij,nj->ni", p_rot, local)
        world[name] = p_rot if rot is None else p_rot @ rot
        if joint.end_site is not None:
            end = np.asarray(joint.end_site, dtype=float)
            positions[f"{name}/end"] = positions[name] + np.einsum("nij,j->ni", world[name], end)
    return positions


# ----------------------------------------------------------------------------------- elbow angles

# (shoulder, elbow, wrist) joint names, {L}/{l} filled per side; the first complete triple wins.
# The shoulder is the joint whose origin is the shoulder: the upper-arm joint, not the clavicle
# (BVH "LeftShoulder" is usually the clavicle, so it only counts next to LeftElbow/LeftWrist).
# A name is also found without a prefix ending in ':' or '_' (mixamorig:, mixamorig_, Character1_).
_ARM_TRIPLES = (
    ("{l}humerus", "{l}radius", "{l}wrist"),  # CMU ASF bone names
    ("{Left}Arm", "{Left}ForeArm", "{Left}Hand"),  # MotionBuilder, CMU BVH, Mixamo
    ("{Left}UpArm", "{Left}LowArm", "{Left}Hand"),
    ("{Left}UpperArm", "{Left}LowerArm", "{Left}Hand"),
    ("{Left}UpperArm", "{Left}ForeArm", "{Left}Hand"),
    ("{Left}Arm", "{Left}Elbow", "{Left}Wrist"),
    ("{Left}Shoulder", "{Left}Elbow", "{Left}Wrist"),
    ("{Left}UpperArm", "{Left}Elbow", "{Left}Wrist"),
    ("Shoulder{Left}", "Elbow{Left}", "Wrist{Left}"),  # Kinect joint names
    ("{l}_shoulder", "{l}_elbow", "{l}_wrist"),
    ("{l}shoulder", "{l}elbow", "{l}wrist"),
    ("{l}_upperarm", "{l}_forearm", "{l}_hand"),
    ("upperarm_{l}", "lowerarm_{l}", "hand_{l}"),  # Unreal
    ("bip01 {l} upperarm", "bip01 {l} forearm", "bip01 {l} hand"),  # 3ds Max Biped
)
_SIDE_WORDS = {"left": {"l": "l", "Left": "left"}, "right": {"l": "r", "Left": "right"}}
_PREFIX_END = re.compile(r"[:_]")


def _lookup(bvh: Bvh) -> dict[str, str]:
    """Lower-cased name -> joint name; a name is also found with any prefix that ends in ':' or
    '_' removed (``mixamorig:LeftArm``, ``Character1_LeftArm``); full names take precedence, then
    longer remainders."""
    table: dict[str, str] = {}
    shorter: list[tuple[int, str, str]] = []
    for name in bvh.joints:
        for match in _PREFIX_END.finditer(name):
            rest = name[match.end():].lower()
            if rest:
                shorter.append((-len(rest), rest, name))
    for _, rest, name in sorted(shorter, key=lambda item: item[0]):
        table.setdefault(rest, name)
    for name in bvh.joints:
        table[name.lower()] = name
    return table


def find_arm(bvh: Bvh, side: str) -> tuple[str, str, str] | None:
    """(shoulder, elbow, wrist) joint names of one side, or None when the file has no such arm."""
    table = _lookup(bvh)
    for triple in _ARM_TRIPLES:
        names = [t.format(**_SIDE_WORDS[side]).lower() for t in triple]
        if all(n in table for n in names):
            return tuple(table[n] for n in names)  # type: ignore[return-value]
    return None


def _joint_list(bvh: Bvh, limit: int = 60) -> str:
    names = list(bvh.joints)
    shown = ", ".join(names[:limit])
    return shown + (f", ... ({len(names)} in all)" if len(names) > limit else "")


def resolve_arms(bvh: Bvh, names: dict[str, tuple[str, str, str] | None] | None = None,
                 path: str | Path | None = None) -> dict[str, tuple[str, str, str] | None]:
    """Each side's (shoulder, elbow, wrist) joints: ``names`` where given (a side given as None has
    no arm), else :func:`find_arm`. A named joint that is not in the file, or no arm found at all,
    is a :class:`MocapFormatError` that lists the joints the file has."""
    where = path if path is not None else bvh.path
    arms: dict[str, tuple[str, str, str] | None] = {}
    for side in SIDES:
        if names is not None and side in names:
            arm = names[side]
            missing = [n for n in arm or () if n not in bvh.joints]
            if missing:
                raise MocapFormatError(where, None, f"{side} arm: no joint(s) "
                                       f"{', '.join(map(repr, missing))}; the joints are: "
                                       f"{_joint_list(bvh)}")
        else:
            arm = find_arm(bvh, side)
        arms[side] = arm
    if not any(arms.values()):
        raise MocapFormatError(where, None, "no arm (shoulder, elbow and wrist joints) found under "
                               f"a known name; the joints are: {_joint_list(bvh)}; name them with "
                               "--arms LEFT_UPPER,LEFT_FORE,LEFT_HAND:RIGHT_UPPER,RIGHT_FORE,"
                               "RIGHT_HAND")
    return arms


def elbows_from_bvh(bvh: Bvh, names: dict[str, tuple[str, str, str] | None] | None = None
                    ) -> dict[str, np.ndarray]:
    """Left and right elbow flexion (deg, 0 = straight) from joint origins.

    ``names`` maps a side to its (shoulder, elbow, wrist) joints (None: that side has no arm) and
    overrides the lookup; it must name joints that exist. A side not found by the lookup is all
    NaN (missing, not an error).
    """
    positions: dict[str, np.ndarray] | None = None
    out: dict[str, np.ndarray] = {}
    for side in SIDES:
        arm = names[side] if names is not None and side in names else find_arm(bvh, side)
        if arm is None:
            out[side] = np.full(len(bvh.motion), np.nan)
            continue
        missing = [n for n in arm if n not in bvh.joints]
        if missing:
            raise KeyError(f"{side} arm: no joint(s) {', '.join(map(repr, missing))} in the BVH")
        if positions is None:
            positions = forward_kinematics_bvh(bvh)
        out[side] = flexion_from_positions(*(positions[n] for n in arm))
    return out
