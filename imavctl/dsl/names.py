"""Names in a mission: points, arena points and poles; looks (``facing``, ``looking at``).

Resolution order: the mission's points, then the arena's ``[points]``; ``looking at NAME`` also
accepts poles (pole first). Unknown names get a did-you-mean hint.
"""

from __future__ import annotations

import difflib
from functools import lru_cache

from imavctl.dsl import ast
from imavctl.dsl.context import Context, fmt_value
from imavctl.dsl.diagnostics import excerpt
from imavctl.dsl.taskgraph import LookAt

XYZ = tuple[float, float, float | None]

_MAX_GUESS_CHARS = 64  # longer words are no typo of a name: no (quadratic) fuzzy matching


def did_you_mean(name: str, candidates: list[str]) -> str | None:
    """The closest candidate(s), case-insensitive: ``"'P3'"`` or ``"one of 'P1', 'P2'"``.

    Parameters
    ----------
    name
        The word the user wrote.
    candidates
        The words it could have meant.

    Returns
    -------
    str | None
        The best match (difflib ratio at least 0.5 for names of 3 characters or fewer, else 0.6),
        quoted, up to five equally good ones; None when nothing is close.
    """
    if len(name) > _MAX_GUESS_CHARS:
        return None
    lowered = {c.lower(): c for c in candidates}
    if name.lower() in lowered:
        return f"'{lowered[name.lower()]}'"
    scored = [
        (difflib.SequenceMatcher(None, name.lower(), low).ratio(), orig)
        for low, orig in lowered.items()
    ]
    cutoff = 0.5 if len(name) <= 3 else 0.6
    good = [(score, orig) for score, orig in scored if score >= cutoff]
    if not good:
        return None
    best = max(score for score, _ in good)
    ties = sorted(orig for score, orig in good if score == best)[:5]
    if len(ties) == 1:
        return f"'{ties[0]}'"
    return "one of " + ", ".join(f"'{t}'" for t in ties)


def name_candidates(ctx: Context, poles: bool) -> list[str]:
    names = list(ctx.points)
    if ctx.arena is not None:
        names += list(ctx.arena.points)
        if poles:
            names += [p.name for p in ctx.arena.poles]
    return names


def unknown_name(ctx: Context, ref: ast.NameRef, poles: bool) -> None:
    """E104 with a did-you-mean or the list of known names."""
    candidates = name_candidates(ctx, poles)
    guess = did_you_mean(ref.name, candidates)
    kind = "point or pole" if poles else "point"
    if guess is not None:
        hint = f"did you mean {guess}?"
    elif ctx.arena is None and not ctx.header_arena_ok:
        hint = "pole and arena point names are checked once the arena is found"
    elif candidates:
        shown = ", ".join(excerpt(c) for c in sorted(candidates)[:12])
        hint = f"known names: {shown}; define new points with `point NAME = (x, y)`"
    else:
        hint = "define it first with `point NAME = (x, y)`"
    ctx.report("E104", f"unknown {kind} '{excerpt(ref.name)}'", ref.span, hint)


def resolve_point(ctx: Context, target: ast.Target) -> tuple[XYZ | None, str | None]:
    """Coordinates in metres (z None = mission altitude) and the point's name; None on error."""
    if isinstance(target, ast.PointLit):
        ok = ctx.finite(target.x, "coordinate") & ctx.finite(target.y, "coordinate")
        z = None
        if target.z is not None:
            z = ctx.altitude(target.z, "the point's altitude")
            if z is None:
                return None, None
        if not ok:
            return None, None
        return (target.x.value, target.y.value, z), None
    name = target.name
    if name in ctx.points:
        return ctx.points[name][1], name
    arena = ctx.arena
    if arena is not None and name in arena.points:
        x, y = arena.points[name]
        return (x, y, None), name
    if arena is not None and name in arena.pole_by_name:
        pole = arena.pole_by_name[name]
        ctx.report(
            "E106",
            f"'{name}' is a pole: the drone cannot fly to its centre",
            target.span,
            "fly to a point beside it and look at it, e.g. "
            f"`goto ({fmt_value(pole.center[0] - 1.5)}, {fmt_value(pole.center[1] - 1.5)}) "
            f"looking at {name}`",
        )
        return None, None
    if arena is None and not ctx.header_arena_ok:
        return None, None  # names of an unknown arena cannot be checked
    unknown_name(ctx, target, poles=False)
    return None, None


@lru_cache(maxsize=4096)
def _facing(yaw_deg: float) -> LookAt:
    """LookAt is immutable: missions repeat a few headings, built once each."""
    return LookAt(kind="direction", yaw_deg=yaw_deg)


_KEEP = LookAt(kind="keep")


def resolve_look(ctx: Context, look: ast.Look | None) -> LookAt | None:
    """Where the drone looks during a move; None after reporting an error."""
    if look is None:
        return _KEEP
    if isinstance(look, ast.Facing):
        if not ctx.finite(look.yaw, "yaw"):
            return None
        yaw = (look.yaw.value + 180.0) % 360.0 - 180.0  # to (-180, 180]
        return _facing(180.0 if yaw == -180.0 else yaw)
    target = look.target
    arena = ctx.arena
    if isinstance(target, ast.NameRef) and arena is not None and target.name in arena.pole_by_name:
        pole = arena.pole_by_name[target.name]
        if not pole.known:
            ctx.report(
                "W501",
                f"pole '{pole.name}' is not known before flight",
                target.span,
                "allowed: the drones look at where the arena file puts it (simulator ground "
                "truth); a real drone only knows it once it has mapped the pole's markers",
            )
        return LookAt(kind="point", point=pole.center, pole=pole.name, pole_known=pole.known)
    if (
        isinstance(target, ast.NameRef)
        and target.name not in ctx.points
        and (arena is None or target.name not in arena.points)
    ):
        if arena is None and not ctx.header_arena_ok:
            return None
        unknown_name(ctx, target, poles=True)
        return None
    xyz, _ = resolve_point(ctx, target)
    if xyz is None:
        return None
    return LookAt(kind="point", point=(xyz[0], xyz[1]))
