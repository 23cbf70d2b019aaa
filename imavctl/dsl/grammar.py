"""The Lark parser of the .imav grammar (imav.lark) and its indentation post-lexer."""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator
from functools import lru_cache
from importlib import resources

from lark import Lark, Token

from imavctl.cache import cache_dir

TAB_WIDTH = 8


class IndentError(Exception):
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
                    tok = tok.update(type=self.keywords[tok.value])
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
                    raise IndentError(line or 1, 1, col)
        while len(levels) > 1:
            levels.pop()
            line = (last.end_line or 1) if last is not None else 1
            yield Token("_DEDENT", "", line=line, column=1, end_line=line, end_column=2)


@lru_cache(maxsize=1)
def lark_parser() -> Lark:
    grammar = resources.files("imavctl.dsl").joinpath("imav.lark").read_text(encoding="utf-8")
    postlex = _IndentPostLexer()
    parser_cache = cache_dir("parser")
    with contextlib.suppress(OSError):  # else lark builds in memory and only logs the failed write
        parser_cache.mkdir(parents=True, exist_ok=True)
    lark = Lark(
        grammar,
        parser="lalr",
        lexer="contextual",
        propagate_positions=True,
        postlex=postlex,
        maybe_placeholders=False,
        # the LALR tables are built once and kept on disk (lark checks the grammar, its options
        # and its own version against the file; a bad or unwritable file means a fresh build)
        cache=str(parser_cache / "imav-lark.cache"),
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
    return {t.name: t.pattern.value for t in lark_parser().terminals}
