"""Syntax errors in words: what was expected after which word, with did-you-mean hints."""

from __future__ import annotations

import difflib
import re

from lark import Token
from lark.exceptions import (
    UnexpectedCharacters,
    UnexpectedEOF,
    UnexpectedInput,
    UnexpectedToken,
)

from imavctl.dsl.ast import SrcSpan
from imavctl.dsl.diagnostics import Diagnostic, excerpt
from imavctl.dsl.grammar import lark_parser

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
    "cruise speed, offline timeout, offline grace, stuck timeout"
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
    """The text of a keyword or punctuation terminal (None for a regexp terminal)."""
    terminals = lark_parser().terminals
    return next(
        (t.pattern.value for t in terminals if t.name == name and t.pattern.type == "str"), None
    )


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
    return f"'{excerpt(str(tok.value), 30)}'"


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
        table = lark_parser().parser.parser.parser.parse_table.states[exc.state.position]
    except (AttributeError, KeyError, TypeError):
        return expected
    accepted = {k for k in table if k.isupper() or k.startswith("_") or k == "$END"}
    return (expected & accepted) or accepted or expected


def syntax_diagnostic(exc: UnexpectedInput, lines: list[str], file: str) -> Diagnostic:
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
