"""Language instructions: the paper's five templates and keyword parsing.

Templates (paper Sec. V-A, from VLG): the first four take an attribute keyword (label, class,
colour, shape); "Get something to {keyword}" takes a function keyword ("eat", "cut", ...), since
"Give me the eat" is not an instruction anyone would give.
"""

from __future__ import annotations

import re

from apeg_mjx.scene_gen.catalog import Catalog, keyword_kind

TEMPLATES = (
    "Give me the {keyword}",
    "Grasp a {keyword}",
    "I want a {keyword} object",
    "I need a {keyword}",
    "Get something to {keyword}",
)
ATTRIBUTE_TEMPLATES = TEMPLATES[:4]
FUNCTION_TEMPLATES = TEMPLATES[4:]


class UnknownKeywordError(ValueError):
    """An instruction that names no keyword of the catalog."""


def templates_for(keyword: str) -> tuple[str, ...]:
    return FUNCTION_TEMPLATES if keyword_kind(keyword) == "function" else ATTRIBUTE_TEMPLATES


def make_instruction(template: str, keyword: str) -> str:
    return template.format(keyword=keyword)


def parse_keyword(instruction: str, catalog: Catalog) -> str:
    """The catalog keyword an instruction names: the longest one found as whole words.

    Raises UnknownKeywordError, listing the known keywords, when there is none.
    """
    text = " " + re.sub(r"[^a-z0-9 ]+", " ", instruction.lower()) + " "
    text = re.sub(r"\s+", " ", text)
    found = [k for k in catalog.keywords if f" {k} " in text]
    if not found:
        raise UnknownKeywordError(
            f"instruction {instruction!r} names no known keyword; known keywords: "
            + ", ".join(catalog.keywords))
    return max(found, key=lambda k: (len(k), k))
