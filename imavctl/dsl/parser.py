"""Parse .imav text into an AST; syntax errors become Diagnostics in words (never a traceback).

Lark LALR with ``propagate_positions=True``. Indentation (the body of ``laps for ...:``) is
turned into _INDENT/_DEDENT tokens by a small post-lexer that reports bad dedents with their
location. On a syntax error the offending line is blanked and the text parsed again, so one run
reports several syntax errors (at most ``MAX_SYNTAX_ERRORS``).
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterator
from functools import lru_cache
from importlib import resources

from lark import Lark, Token, Tree
from lark.exceptions import (
    LarkError,
    UnexpectedCharacters,
    UnexpectedEOF,
    UnexpectedInput,
    UnexpectedToken,
)

from imavctl.dsl import ast
from imavctl.dsl.ast import SrcSpan
from imavctl.dsl.diagnostics import Diagnostic

MAX_SYNTAX_ERRORS = 10
TAB_WIDTH = 8


class _IndentError(Exception):
    def __init__(self, line: int, col: int, end_col: int):
        super().__init__("inconsistent indentation")
        self.line, self.col, self.end_col = line, col, end_col


class _IndentPostLexer:
    """Emit _INDENT/_DEDENT after _NL tokens, like Python; positions at the indented line."""

    always_accept = ("_NL",)

    def __init__(self) -> None:
        self.keywords: dict[
            str, str
        ] = {}  # keyword text -> terminal name, filled once the grammar is built

    def process(self, stream: Iterator[Token]) -> Iterator[Token]:
        levels = [0]
        last: Token | None = None
        for tok in stream:
            last = tok
            if tok.type != "_NL":
                # keywords are reserved: the contextual lexer would read `goto facing` as a point named
                # "facing"; retyping makes the error say what is missing instead
                if tok.type == "NAME" and tok.value in self.keywords:
                    tok = Token(
                        self.keywords[tok.value],
                        tok.value,
                        tok.start_pos,
                        tok.line,
                        tok.column,
                        tok.end_line,
                        tok.end_column,
                        tok.end_pos,
                    )
                yield tok
                continue
            yield tok
            indent_str = tok.value.rsplit("\n", 1)[1]
            indent = indent_str.count(" ") + indent_str.count("\t") * TAB_WIDTH
            line = tok.end_line or tok.line
            col = tok.end_column or 1
            if indent > levels[-1]:
                levels.append(indent)
                yield Token(
                    "_INDENT", indent_str, line=line, column=1, end_line=line, end_column=col
                )
            else:
                while indent < levels[-1]:
                    levels.pop()
                    yield Token(
                        "_DEDENT",
                        indent_str,
                        line=line,
                        column=col,
                        end_line=line,
                        end_column=col + 1,
                    )
                if indent != levels[-1]:
                    raise _IndentError(line or 1, 1, col)
        while len(levels) > 1:
            levels.pop()
            line = (last.end_line or 1) if last is not None else 1
            yield Token("_DEDENT", "", line=line, column=1, end_line=line, end_column=2)


@lru_cache(maxsize=1)
def _parser() -> Lark:
    grammar = resources.files("imavctl.dsl").joinpath("imav.lark").read_text(encoding="utf-8")
    postlex = _IndentPostLexer()
    lark = Lark(
        grammar,
        parser="lalr",
        lexer="contextual",
        propagate_positions=True,
        postlex=postlex,
        maybe_placeholders=False,
    )
    name_re = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
    postlex.keywords = {
        t.pattern.value: t.name
        for t in lark.terminals
        if t.pattern.type == "str" and name_re.match(t.pattern.value)
    }
    return lark


def grammar_terminals() -> dict[str, str]:
    """Terminal name -> its literal text (keywords/punctuation) or regexp (for test generators)."""
    return {t.name: t.pattern.value for t in _parser().terminals}


# ---------------------------------------------------------------------------------------------
# Syntax errors in words

_NAMED_WORDS = {
    "NUMBER": "a number",
    "NAME": "a name",
    "STRING": 'a quoted name like "imav2013"',
    "_NL": "the end of the line",
    "_INDENT": "an indented block of waypoints",
    "_DEDENT": "the end of the indented block",
    "$END": "the end of the file",
    "LENGTH_UNIT": "a length unit (m, cm)",
    "TIME_UNIT": "a time unit (s, min)",
    "ANGLE_UNIT": "an angle unit (deg, rad)",
    "SPEED_UNIT": "a speed unit (m/s)",
    "TAKE_OFF": "'take-off'",
}

STATEMENT_WORDS = (
    "take-off, goto, climb to, laps for, hover, sleep, land, point, altitude, tolerance, "
    "cruise speed, offline timeout, offline grace"
)

_STATEMENT_KEYWORDS = [
    "take-off",
    "goto",
    "climb",
    "laps",
    "hover",
    "sleep",
    "land",
    "point",
    "altitude",
    "tolerance",
    "cruise",
    "offline",
    "mission",
]

_STATEMENT_STARTERS = {"goto", "land", "hover", "sleep", "laps", "point", "altitude", "mission"}


def _literal(name: str) -> str | None:
    terms = grammar_terminals()
    pattern = terms.get(name)
    for t in _parser().terminals:
        if t.name == name and t.pattern.type == "str":
            return pattern
    return None


def _expected_words(expected: set[str]) -> str:
    names = set(expected)
    literals = {n: _literal(n) for n in names}
    texts = {v for v in literals.values() if v}
    if texts & _STATEMENT_STARTERS and len(texts & _STATEMENT_STARTERS) >= 3:
        extra = ""
        if "LPAR" in names:
            extra = " or a waypoint like (1.2, -3.0)"
        return f"a statement ({STATEMENT_WORDS}){extra}"
    parts: list[str] = []
    if "LPAR" in names and "NAME" in names:
        parts.append("a point like (1.2, -3.0) or a point name")
        names -= {"LPAR", "NAME"}
    elif "LPAR" in names:
        parts.append("a point like (1.2, -3.0)")
        names.discard("LPAR")
    if "NUMBER" in names:
        parts.append("a number")
        names.discard("NUMBER")
    keyword_parts = sorted(f"'{literals[n]}'" for n in names if literals.get(n))
    named_parts = [_NAMED_WORDS.get(n, n.lower()) for n in sorted(names) if not literals.get(n)]
    parts += keyword_parts + named_parts
    if not parts:
        return "something else"
    if len(parts) == 1:
        return parts[0]
    return ", ".join(parts[:-1]) + " or " + parts[-1]


_PREV_WORD = re.compile(r"([A-Za-z_][\w-]*|[^\s\w])\s*$")


def _previous_word(lines: list[str], line: int, col: int) -> str | None:
    if not 1 <= line <= len(lines):
        return None
    before = lines[line - 1][: max(0, col - 1)]
    m = _PREV_WORD.search(before)
    return m.group(1) if m else None


def _describe_token(tok: Token) -> str:
    if tok.type == "_NL":
        return "end of the line"
    if tok.type == "$END":
        return "end of the file"
    if tok.type == "_INDENT":
        return "indentation"
    if tok.type == "_DEDENT":
        return "end of the indented block"
    text = str(tok.value)
    if len(text) > 30:
        text = text[:27] + "..."
    return f"'{_printable(text)}'"


def _printable(text: str) -> str:
    return "".join(ch if ch.isprintable() else f"\\u{ord(ch):04x}" for ch in text)


# words people write for the language's units -> the unit (None: no such unit, with advice)
_UNIT_WORDS: dict[str, tuple[str | None, str]] = {
    **dict.fromkeys(("sec", "secs", "second", "seconds", "sek"), ("s", "TIME_UNIT")),
    **dict.fromkeys(("mins", "minute", "minutes", "mn"), ("min", "TIME_UNIT")),
    **dict.fromkeys(("h", "hr", "hrs", "hour", "hours"), (None, "TIME_UNIT")),
    **dict.fromkeys(("ms", "msec"), (None, "TIME_UNIT")),
    **dict.fromkeys(("degree", "degrees", "degs", "dg"), ("deg", "ANGLE_UNIT")),
    **dict.fromkeys(("radian", "radians", "rads"), ("rad", "ANGLE_UNIT")),
    **dict.fromkeys(("meter", "meters", "metre", "metres", "mtr"), ("m", "LENGTH_UNIT")),
    **dict.fromkeys(
        ("centimeter", "centimeters", "centimetre", "centimetres"), ("cm", "LENGTH_UNIT")
    ),
    **dict.fromkeys(("mm", "km"), (None, "LENGTH_UNIT")),
    **dict.fromkeys(("mps", "ms-1"), ("m/s", "SPEED_UNIT")),
}

_NO_UNIT_ADVICE = {
    "TIME_UNIT": "durations are in s or min (an hour is `60 min`)",
    "LENGTH_UNIT": "lengths are in m or cm",
    "ANGLE_UNIT": "angles are in deg or rad",
    "SPEED_UNIT": "speeds are in m/s",
}


def _word_hint(word: str, expected: set[str]) -> str | None:
    """Did-you-mean for a unit or keyword the parser did not expect (``5 sec``, ``faceing``)."""
    if len(word) > 32:
        return None
    low = word.lower()
    unit = _UNIT_WORDS.get(low)
    if unit is not None and unit[1] in expected:
        if unit[0] is None:
            return f"'{word}' is not a unit here: {_NO_UNIT_ADVICE[unit[1]]}"
        advice = _NO_UNIT_ADVICE[unit[1]]
        return f"did you mean '{unit[0]}'? {advice[0].upper()}{advice[1:]}"
    keywords = [lit for lit in (_literal(n) for n in expected) if lit and lit[:1].isalpha()]
    guess = difflib.get_close_matches(low, keywords, n=1, cutoff=0.6)
    if guess:
        return f"did you mean '{guess[0]}'?"
    units = [u for n in expected if n.endswith("_UNIT") for u in _UNITS_OF.get(n, ())]
    guess = difflib.get_close_matches(low, units, n=1, cutoff=0.5)
    if guess:
        return f"did you mean '{guess[0]}'?"
    return None


_UNITS_OF = {
    "TIME_UNIT": ("s", "min"),
    "LENGTH_UNIT": ("m", "cm"),
    "ANGLE_UNIT": ("deg", "rad"),
    "SPEED_UNIT": ("m/s",),
}


def _table_expected(exc: UnexpectedToken) -> set[str]:
    """Terminals the parser state really accepts (the lexer's set also lists always-accepted _NL)."""
    expected = {e for e in (exc.expected or ()) if not e.startswith("__") and e != "COMMENT"}
    try:
        table = _parser().parser.parser.parser.parse_table.states[exc.state.position]
    except (AttributeError, KeyError, TypeError):
        return expected
    accepted = {k for k in table if k.isupper() or k.startswith("_") or k == "$END"}
    return (expected & accepted) or accepted or expected


def _syntax_diagnostic(exc: UnexpectedInput, lines: list[str], file: str) -> Diagnostic:
    line = getattr(exc, "line", None) or 1
    col = getattr(exc, "column", None) or 1
    if line < 1:
        line = max(1, len(lines))
    end_col = col + 1
    hint: str | None = None
    prev_tok: str | None = None
    if isinstance(exc, UnexpectedCharacters):
        ch = (
            lines[line - 1][col - 1]
            if 1 <= line <= len(lines) and 1 <= col <= len(lines[line - 1])
            else "?"
        )
        what = f"unexpected character '{_printable(ch)}'"
        expected = set(exc.allowed or ())
        if (ch.isdigit() or ch.isnumeric()) and not ch.isascii():
            hint = (
                f"numbers are written with the ASCII digits 0-9; '{_printable(ch)}' is "
                f"U+{ord(ch):04X}"
            )
        elif not ch.isascii() and ch in "\uff0e\uff0c\uff08\uff09\uff0d\uff0b":
            hint = "write the ASCII character: full-width punctuation is not part of the language"
        # quoted strings and names are the usual culprits: a quote never closed, a stray symbol
        if ch == '"':
            hint = 'names in quotes must be closed on the same line: mission "name" in arena "imav2013"'
    elif isinstance(exc, UnexpectedToken):
        tok = exc.token
        if tok.type == "$END":
            line = max(1, len(lines))
            col = len(lines[line - 1]) + 1 if lines else 1
        else:
            line, col = tok.line or line, tok.column or col
            if tok.end_line == tok.line and tok.end_column:
                end_col = max(col + 1, tok.end_column)
        what = f"unexpected {_describe_token(tok)}"
        expected = _table_expected(exc)
        history = getattr(exc, "token_history", None)
        if (
            history
            and history[-1] is not None
            and history[-1].type not in ("_NL", "_INDENT", "_DEDENT")
        ):
            prev_tok = str(history[-1].value)
        if tok.type == "_INDENT":
            hint = "only the waypoints of a `laps for ...:` block are indented"
        elif expected == {"_INDENT"}:
            hint = "indent the waypoints of the laps block, one a line, e.g. `    (-0.3, 1.7) looking at P2`"
        elif tok.type == "NAME" and expected & {"NUMBER"}:
            hint = "numbers are written like 1.5, -3.0 or 2e-1 (nan and inf are not numbers)"
        elif tok.type == "NAME":
            hint = _word_hint(str(tok.value), expected)
    elif isinstance(exc, UnexpectedEOF):
        line = max(1, len(lines))
        col = len(lines[line - 1]) + 1 if lines else 1
        what = "unexpected end of the file"
        expected = set(exc.expected or ())
    else:  # pragma: no cover - lark only raises the three above
        what = "syntax error"
        expected = set()
    prev = prev_tok if prev_tok is not None else _previous_word(lines, line, col)
    message = what
    if expected:
        message += f": expected {_expected_words(expected)}"
    if prev is not None and "statement (" not in message:
        message += f" after '{_printable(prev)}'"
    if hint is None and "'('" not in message and "a point like" in message:
        hint = "a point is written (x, y) or (x, y, z) in metres, or the name of a `point`"
    if hint is None and "a statement (" in message:
        first = (
            re.match(r"[A-Za-z_-]+", lines[line - 1][col - 1 :])
            if 1 <= line <= len(lines)
            else None
        )
        guess = (
            difflib.get_close_matches(first.group(0).lower(), _STATEMENT_KEYWORDS, n=1, cutoff=0.6)
            if first
            else []
        )
        if guess:
            hint = f"did you mean '{guess[0]}'?"
        else:
            hint = "each line holds one statement, e.g. `goto (1.2, -3.0) facing 90 deg`"
    return Diagnostic("E001", message, SrcSpan(line, col, line, end_col), hint, file)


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
    if kind in ("altitude", "tolerance", "offline_timeout", "offline_grace", "cruise"):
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
    if kind == "hover":
        return ast.Hover(_quantity(ch[0]), span)
    if kind == "sleep":
        return ast.Sleep(_quantity(ch[0]), span)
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
            return _merge(_to_program(_parser().parse("\n".join(fast_work))), fast), []
        except (LarkError, _IndentError, RecursionError, ValueError, IndexError, AssertionError):
            pass  # any error: parse the whole text with Lark, for the same messages as always
    diagnostics: list[Diagnostic] = []
    blanked: set[int] = set()
    work = lines[:]
    for _ in range(MAX_SYNTAX_ERRORS):
        try:
            tree = _parser().parse("\n".join(work))
        except _IndentError as exc:
            diag = Diagnostic(
                "E002",
                "this line's indentation does not match any enclosing block",
                SrcSpan(exc.line, 1, exc.line, max(2, exc.end_col)),
                "indent every waypoint of a `laps` block by the same amount (e.g. 4 spaces)",
                file,
            )
        except UnexpectedInput as exc:
            diag = _syntax_diagnostic(exc, lines, file)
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
