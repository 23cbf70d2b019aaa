"""Parse .imav text into an AST; syntax errors become Diagnostics in words (never a traceback).

Lark LALR with ``propagate_positions=True``. Indentation (the body of ``laps for ...:``) is
turned into _INDENT/_DEDENT tokens by a small post-lexer that reports bad dedents with their
location. On a syntax error the offending line is blanked and the text parsed again, so one run
reports several syntax errors (at most ``MAX_SYNTAX_ERRORS``). The Lark parser and the
post-lexer are in grammar.py, the syntax errors in words in syntax_errors.py.
"""

from __future__ import annotations

import math
import re

from lark import Token, Tree
from lark.exceptions import (
    LarkError,
    UnexpectedInput,
)

from imavctl.dsl import ast
from imavctl.dsl.ast import SrcSpan
from imavctl.dsl.diagnostics import Diagnostic
from imavctl.dsl.grammar import TAB_WIDTH, IndentError, grammar_terminals, lark_parser
from imavctl.dsl.syntax_errors import syntax_diagnostic

__all__ = ["MAX_SYNTAX_ERRORS", "grammar_terminals", "lark_parser", "normalize_source", "parse"]

MAX_SYNTAX_ERRORS = 10

# ---------------------------------------------------------------------------------------------
# Tree -> AST


def _span_tok(tok: Token) -> SrcSpan:
    line = tok.line or 1
    col = tok.column or 1
    end_line = tok.end_line or line
    end_col = tok.end_column or col + len(str(tok))
    return SrcSpan(line, col, end_line, end_col)


def _span_tree(tree: Tree) -> SrcSpan:
    m = tree.meta
    if getattr(m, "empty", True):
        return SrcSpan(1, 1, 1, 2)
    return SrcSpan(m.line, m.column, m.end_line, m.end_column)


_UNIT_SCALE = {"m": 1.0, "cm": 0.01, "s": 1.0, "min": 60.0, "deg": 1.0, "m/s": 1.0}


def _number(text: str) -> float:
    try:
        return float(text)
    except (ValueError, OverflowError):  # pragma: no cover - the lexer only lets numbers through
        return math.inf


def _make_quantity(number: str, unit: str | None, span: SrcSpan) -> ast.Quantity:
    value = _number(number)
    raw = number
    if unit is not None:
        raw += " " + unit
        if unit == "rad":
            value = math.degrees(value) if math.isfinite(value) else value
        else:
            value = value * _UNIT_SCALE[unit]
    return ast.Quantity(value, span, raw)


def _quantity(tree: Tree) -> ast.Quantity:
    unit = str(tree.children[1]) if len(tree.children) > 1 else None
    return _make_quantity(str(tree.children[0]), unit, _span_tree(tree))


def _point(tree: Tree) -> ast.PointLit:
    coords = [_quantity(c) for c in tree.children if isinstance(c, Tree)]
    return ast.PointLit(
        coords[0], coords[1], coords[2] if len(coords) > 2 else None, _span_tree(tree)
    )


def _target(node: Tree) -> ast.Target:
    if node.data == "point":
        return _point(node)
    tok = node.children[0]
    assert isinstance(tok, Token)
    return ast.NameRef(str(tok), _span_tok(tok))


def _look(node: Tree) -> ast.Look:
    if node.data == "facing":
        return ast.Facing(_quantity(node.children[0]), _span_tree(node))
    return ast.LookingAt(_target(node.children[0]), _span_tree(node))


def _split_target_look(children: list) -> tuple[ast.Target | None, ast.Look | None]:
    target = look = None
    for child in children:
        if isinstance(child, Tree):
            if child.data in ("point", "name_ref"):
                target = _target(child)
            elif child.data in ("facing", "looking_at"):
                look = _look(child)
    return target, look


def _statement(node: Tree) -> ast.Statement:
    kind = node.data
    span = _span_tree(node)
    ch = node.children
    if kind == "header":
        mission, arena = ch[0], ch[1]
        assert isinstance(mission, Token) and isinstance(arena, Token)
        return ast.Header(
            str(mission)[1:-1], str(arena)[1:-1], span, _span_tok(mission), _span_tok(arena)
        )
    if kind in (
        "altitude",
        "tolerance",
        "offline_timeout",
        "offline_grace",
        "stuck_timeout",
        "cruise",
    ):
        name = "cruise_speed" if kind == "cruise" else str(kind)
        return ast.Setting(name, tuple(_quantity(c) for c in ch if isinstance(c, Tree)), span)
    if kind == "point_def":
        name_tok = ch[0]
        assert isinstance(name_tok, Token) and isinstance(ch[1], Tree)
        return ast.PointDef(str(name_tok), _point(ch[1]), span, _span_tok(name_tok))
    if kind == "take_off":
        return ast.TakeOff(span)
    if kind in ("goto", "waypoint"):
        target, look = _split_target_look(ch)
        assert target is not None
        if kind == "waypoint":  # the rule includes the newline: span the point and its look only
            first = next((c for c in ch if isinstance(c, Token) and c.type != "_NL"), None)
            start = _span_tok(first) if first is not None else target.span
            end = look.span if look is not None else target.span
            span = SrcSpan(start.line, start.col, end.end_line, end.end_col)
        return ast.Goto(target, look, span)
    if kind == "climb":
        _, look = _split_target_look(ch)
        return ast.Climb(_quantity(ch[0]), look, span)
    if kind in ("hover", "sleep"):
        return ast.Pause("hover" if kind == "hover" else "sleep", _quantity(ch[0]), span)
    if kind == "land":
        in_zone = any(isinstance(c, Tree) and c.data == "in_zone" for c in ch)
        _, look = _split_target_look(ch)
        hover = next((c for c in ch if isinstance(c, Tree) and c.data == "land_hover"), None)
        return ast.Land(
            in_zone, look, span, _quantity(hover.children[0]) if hover is not None else None
        )
    if kind == "laps":
        budget = _quantity(ch[0])
        body = tuple(_statement(c) for c in ch[1:] if isinstance(c, Tree) and c.data == "waypoint")
        head = SrcSpan(span.line, span.col, span.line, budget.span.end_col + 1)
        return ast.Laps(budget, body, span, head)  # type: ignore[arg-type]
    raise ValueError(f"unknown statement {kind}")  # pragma: no cover - grammar and AST agree


def _to_program(tree: Tree) -> ast.Program:
    return ast.Program(tuple(_statement(c) for c in tree.children if isinstance(c, Tree)))


# ---------------------------------------------------------------------------------------------


def normalize_source(text: str) -> str:
    """One newline convention; always a trailing newline (statements end with one)."""
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    if text.startswith("\ufeff"):
        text = text[1:]
    return text if text.endswith("\n") else text + "\n"


def _indent_of(line: str) -> int:
    stripped = line.lstrip(" \t")
    head = line[: len(line) - len(stripped)]
    return head.count(" ") + head.count("\t") * TAB_WIDTH


def _blank_block(work: list[str], index: int) -> None:
    """Blank a bad line and the indented block under it (so one error does not cascade)."""
    base = _indent_of(work[index])
    work[index] = ""
    for k in range(index + 1, len(work)):
        text = work[k]
        if not text.strip() or text.lstrip().startswith("#"):
            continue
        if _indent_of(text) <= base:
            break
        work[k] = ""


# The most common statement, `goto (x, y[, z]) [facing A [unit]]` on a line of its own, read by
# one regular expression (Lark's pure-Python LALR costs ~50 us a token: a 5 MB mission of gotos
# took a minute). Its language is a subset of the grammar's and it builds the same AST, spans
# included (tests/test_dsl_parser.py compares the two); every other line goes to Lark.
_WS = r"[\t \f]*"
_NUM = r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
_COORD = rf"({_NUM})(?:{_WS}(m|cm)\b)?"
_FAST_GOTO = re.compile(
    rf"(goto){_WS}(\(){_WS}{_COORD}{_WS},{_WS}{_COORD}(?:{_WS},{_WS}{_COORD})?{_WS}(\))"
    rf"(?:{_WS}(facing){_WS}({_NUM})(?:{_WS}(deg|rad)\b)?)?{_WS}(?:#[^\n]*)?\Z"
)


def _fast_goto(line: str, lineno: int) -> ast.Goto | None:
    m = _FAST_GOTO.match(line)
    if m is None:
        return None

    def span(a: int, b: int) -> SrcSpan:
        return SrcSpan(lineno, m.start(a) + 1, lineno, m.end(b) + 1)

    coords = []
    for g in (3, 5, 7):
        if m.group(g) is not None:
            unit_group = g + 1
            last = unit_group if m.group(unit_group) is not None else g
            coords.append(_make_quantity(m.group(g), m.group(unit_group), span(g, last)))
    point = ast.PointLit(coords[0], coords[1], coords[2] if len(coords) > 2 else None, span(2, 9))
    look = None
    end = 9
    if m.group(10) is not None:
        last = 12 if m.group(12) is not None else 11
        angle = _make_quantity(m.group(11), m.group(12), span(11, last))
        look = ast.Facing(angle, span(10, last))
        end = last
    return ast.Goto(point, look, span(1, end))


def _fast_statements(work: list[str]) -> dict[int, ast.Statement]:
    """Lines (0-based) read by the fast path, blanked in ``work`` for Lark."""
    found: dict[int, ast.Statement] = {}
    after_colon = False
    for i, line in enumerate(work):
        if line.startswith("goto") and not after_colon:
            stmt = _fast_goto(line, i + 1)
            if stmt is not None:
                found[i] = stmt
                work[i] = ""
                continue
        stripped = line.split("#", 1)[0].strip()
        if stripped:
            after_colon = stripped.endswith(":")
    return found


def _merge(program: ast.Program, fast: dict[int, ast.Statement]) -> ast.Program:
    if not fast:
        return program
    merged = [(s.span.line, s) for s in program.statements]
    merged += [(i + 1, s) for i, s in fast.items()]
    merged.sort(key=lambda item: item[0])
    return ast.Program(tuple(s for _, s in merged))


def parse(text: str, file: str = "<mission>") -> tuple[ast.Program | None, list[Diagnostic]]:
    """Parse source text. Returns (program, []) or (None, syntax diagnostics)."""
    text = normalize_source(text)
    lines = text.split("\n")
    fast_work = lines[:]
    fast = _fast_statements(fast_work)
    if fast:
        try:
            return _merge(_to_program(lark_parser().parse("\n".join(fast_work))), fast), []
        except (LarkError, IndentError, RecursionError, ValueError, IndexError, AssertionError):
            pass  # any error: parse the whole text with Lark, for the same messages as always
    diagnostics: list[Diagnostic] = []
    blanked: set[int] = set()
    work = lines[:]
    for _ in range(MAX_SYNTAX_ERRORS):
        try:
            tree = lark_parser().parse("\n".join(work))
        except IndentError as exc:
            diag = Diagnostic(
                "E002",
                "this line's indentation does not match any enclosing block",
                SrcSpan(exc.line, 1, exc.line, max(2, exc.end_col)),
                "indent every waypoint of a `laps` block by the same amount (e.g. 4 spaces)",
                file,
            )
        except UnexpectedInput as exc:
            diag = syntax_diagnostic(exc, lines, file)
        except (
            LarkError,
            RecursionError,
            ValueError,
            IndexError,
            AssertionError,
        ) as exc:  # defensive
            diag = Diagnostic(
                "E001",
                f"cannot parse this mission ({type(exc).__name__})",
                SrcSpan(1, 1, 1, 2),
                None,
                file,
            )
            diagnostics.append(diag)
            return None, diagnostics
        else:
            if diagnostics:
                return None, diagnostics
            try:
                return _to_program(tree), []
            except (ValueError, IndexError, AssertionError, AttributeError) as exc:  # defensive
                return None, [
                    Diagnostic(
                        "E001", f"cannot read this mission ({type(exc).__name__})", None, None, file
                    )
                ]
        if diagnostics and (
            (diag.span, diag.message) == (diagnostics[-1].span, diagnostics[-1].message)
            or diag.message.startswith(
                "unexpected end of the file"
            )  # a cascade of the lines blanked
        ):
            break
        diagnostics.append(diag)
        bad = diag.span.line if diag.span else 0
        if bad in blanked or not 1 <= bad <= len(work):
            break
        blanked.add(bad)
        _blank_block(work, bad - 1)
    return None, diagnostics
