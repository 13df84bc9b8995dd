"""Markdown that renders as written: hgp-ppl's docstrings and pages, for MkDocs.

mkdocs.yml loads this file twice: as a Griffe extension of the mkdocstrings
Python handler (``extensions:``), for the API reference, and as an MkDocs hook
(``hooks:``), for the pages.

**Docstrings** are plain prose with a little reStructuredText, written for
``help()`` and Sphinx-minded readers.  Some of it would render badly as
Markdown, so the extension rewrites each docstring's text before mkdocstrings
parses it:

* Cross-reference roles (``:class:`~hgp_ppl.camera.Camera```, ``:func:`refine```,
  ``:mod:`samplers.base```, ...) become optional autorefs: a link to the API page
  where the object is rendered, or plain code where it is not (a private name, a
  module left out of the reference, the standard library).  Names are resolved
  in the docstring's own scope, as Sphinx does: ``:func:`refine``` in
  ``hgp_ppl.refine`` is ``hgp_ppl.refine.refine``; a leading ``~`` shows only the
  last component; a leading ``.`` is relative to the current package.
* An attribute's ``#:`` comment lines (Sphinx's convention) become its docstring.
* Nested lists and an item's later paragraphs, indented to the item's text as
  reST has them, are re-indented to the four spaces Python-Markdown needs.
* Literal blocks (a paragraph ending in ``::`` and an indented block after it)
  become fenced code blocks, inside the list item they belong to: Markdown would
  otherwise show the ``::`` and, inside a list item, fold the block into the text.

**Pages** are written as GitHub renders Markdown (the README links to them
there).  Python-Markdown differs on lists, so the hook gives it what GitHub
reads: a list that starts right under a paragraph line gets the blank line
Python-Markdown needs (else it is text of the paragraph), and nested lists and
an item's later paragraphs, indented to the item's text (two columns after
``- ``), are re-indented to four spaces (else they are flattened or end the
list).  Fenced code is left alone, apart from moving with its list item.
"""

from __future__ import annotations

import html
import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|data|meth|mod|attr|exc|obj|const):`(?P<tilde>~?)(?P<name>[^`<>]+?)`")


def _target(obj: griffe.Object, name: str) -> str:
    """The full dotted path that ``name`` means in the scope of ``obj`` (best effort)."""
    if name.startswith("."):
        module = obj.module
        package = module if module.is_init_module else (module.parent or module)
        return f"{package.path}{name}"
    first, _, rest = name.partition(".")
    try:
        resolved = obj.resolve(first)
    except (griffe.NameResolutionError, griffe.AliasResolutionError, griffe.CyclicAliasError):
        return name
    return f"{resolved}.{rest}" if rest else resolved


def _roles(obj: griffe.Object, text: str) -> str:
    def replace(match: re.Match) -> str:
        name = match["name"].strip()
        shown = name.rsplit(".", 1)[-1] if match["tilde"] else name.lstrip(".")
        target = html.escape(_target(obj, name), quote=True)
        return f'<autoref identifier="{target}" optional><code>{html.escape(shown)}</code></autoref>'

    return _ROLE.sub(replace, text)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


_LIST_ITEM = re.compile(r"^( *)([-*+]|\d+[.)]) +(?=\S)")
_FENCE = re.compile(r"^ *(?P<marker>`{3,}|~{3,})")


def _list_indents(text: str) -> str:
    """Re-indent list items' content from its text's column to Markdown's four spaces a level.

    reST and GitHub indent a nested list or a second paragraph to the item's text
    (two columns after ``- ``); Python-Markdown wants four, and otherwise
    flattens it.  A fenced block moves with the line that opens it.
    """
    lines = text.split("\n")
    stack: list[tuple[int, int]] = []  # open items: (content column in the source, in the output)
    fence: tuple[str, int] | None = None  # an open fence: its marker and how far it moved
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        indent = _indent(line)
        if fence is not None:
            marker, shift = fence
            lines[i] = " " * max(indent + shift, 0) + line.lstrip(" ")
            if line.strip() == marker:
                fence = None
            continue
        while stack and indent < stack[-1][0]:
            stack.pop()
        source, target = stack[-1] if stack else (0, 0)
        new_indent = target + indent - source
        lines[i] = " " * new_indent + line.lstrip(" ")
        if opening := _FENCE.match(line):
            fence = (opening["marker"], new_indent - indent)
        elif item := _LIST_ITEM.match(line):
            stack.append((item.end(), new_indent + 4))
    return "\n".join(lines)


def _gfm_list_breaks(text: str) -> str:
    """A blank line before a list that interrupts a paragraph, as GitHub reads it (Python-Markdown does not)."""
    out: list[str] = []
    fence: str | None = None
    block_is_list = False  # the current block (since the last blank line) opened with a list item
    previous_blank = True
    for line in text.split("\n"):
        if fence is not None:
            if line.strip() == fence:
                fence = None
            out.append(line)
            continue
        if opening := _FENCE.match(line):
            fence = opening["marker"]
        if not line.strip():
            previous_blank = True
            out.append(line)
            continue
        item = _LIST_ITEM.match(line) if _indent(line) < 4 else None
        if previous_blank:
            block_is_list = item is not None
        elif item and not block_is_list and item[2] in ("-", "*", "+", "1.", "1)"):
            out.append("")
            block_is_list = True
        previous_blank = False
        out.append(line)
    return "\n".join(out)


def _literal_blocks(text: str) -> str:
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    in_fence = False
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith("```"):
            in_fence = not in_fence
        if in_fence or not line.rstrip().endswith("::"):
            out.append(line)
            i += 1
            continue
        # The indented block: after blank lines, every line indented past this one.
        j = i + 1
        while j < len(lines) and not lines[j].strip():
            j += 1
        if j == len(lines) or _indent(lines[j]) <= _indent(line):
            out.append(line)
            i += 1
            continue
        block_indent = _indent(lines[j])
        k = j
        while k < len(lines) and (not lines[k].strip() or _indent(lines[k]) >= block_indent):
            k += 1
        while k > j and not lines[k - 1].strip():
            k -= 1
        # As in reST: "text::" reads "text:", "text ::" reads "text", a bare "::" goes.
        before = line.rstrip()[:-2]
        if before.strip():
            out.append(before.rstrip() if before.endswith(" ") else before + ":")
        out.append("")
        # The fence keeps the paragraph's indentation, so a block in a list item stays in it.
        item = _LIST_ITEM.match(line)
        pad = " " * (_indent(line) + 4 if item else _indent(line))
        out.append(pad + "```")
        out.extend(pad + l[block_indent:] if l.strip() else "" for l in lines[j:k])
        out.append(pad + "```")
        out.append("")
        i = k
        while i < len(lines) and not lines[i].strip():
            i += 1
    return "\n".join(out)


def _comment_docstring(attr: griffe.Object) -> None:
    """Give an attribute the ``#:`` comment lines right above it as its docstring (Sphinx's convention)."""
    if attr.lineno is None or attr.filepath is None or isinstance(attr.filepath, list):
        return
    try:
        lines = attr.lines_collection[attr.filepath]
    except KeyError:
        return
    doc: list[str] = []
    i = attr.lineno - 2  # the line above, 0-based
    while i >= 0 and lines[i].lstrip().startswith("#:"):
        doc.insert(0, lines[i].lstrip()[2:].removeprefix(" "))
        i -= 1
    if doc:
        attr.docstring = griffe.Docstring("\n".join(doc), lineno=i + 2, endlineno=attr.lineno - 1, parent=attr)


class SphinxRoles(griffe.Extension):
    """Rewrite the reST of every docstring of a loaded package (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        self._walk(pkg, seen=set())

    def _walk(self, obj: griffe.Object, seen: set[str]) -> None:
        if obj.path in seen:
            return
        seen.add(obj.path)
        done = obj.extra["hgp_ppl_docs"]  # a package loaded twice is rewritten once
        if not done.get("rewritten"):
            done["rewritten"] = True
            if obj.docstring is None and obj.is_attribute:
                _comment_docstring(obj)
            if obj.docstring is not None:
                obj.docstring.value = _literal_blocks(_list_indents(_roles(obj, obj.docstring.value)))
        for member in obj.members.values():
            if member.is_alias:
                continue
            self._walk(member, seen)


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    """MkDocs hook: a page's lists as GitHub renders them (see the module docstring)."""
    return _list_indents(_gfm_list_breaks(markdown))
