"""A griffe extension for the API reference (mkdocs.yml): slipjax's docstrings use a few
reStructuredText forms that Markdown does not know. Rewritten for the site only (the
sources are not touched):

- Sphinx roles (``:func:`x```, ``:class:`~a.b```...) become code, linked where the name
  is documented (an optional cross-reference: a private or external name stays plain
  code, without a warning);
- simple tables (``===  ===`` rules) become Markdown tables;
- a paragraph ending in ``::`` before a literal block ends in ``:``.
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:func|class|mod|data|meth|attr|obj|exc|const):`(~?)([^`]+)`")
RULE = re.compile(r"^(\s*)(=+)((?: +=+)+)\s*$")


def _role(match, module: str) -> str:
    tilde, target = match.groups()
    text = target.split(".")[-1] if tilde else target
    ident = target if "." in target else f"{module}.{target}"
    return f'<autoref identifier="{ident}" optional><code>{text}</code></autoref>'


def _cells(line: str, spans) -> list[str]:
    cells = []
    for i, (lo, hi) in enumerate(spans):
        end = spans[i + 1][0] if i + 1 < len(spans) else None
        cells.append(line[lo:end].strip())
    return cells


def _tables(text: str) -> str:
    """Simple reST tables (a rule, a header row, a rule, rows, a rule) as Markdown."""
    lines = text.split("\n")
    out, i = [], 0
    while i < len(lines):
        m = RULE.match(lines[i])
        if not m or i + 2 >= len(lines) or not RULE.match(lines[i + 2]):
            out.append(lines[i])
            i += 1
            continue
        indent = len(m.group(1))
        spans = [(s.start() + indent, s.end() + indent)
                 for s in re.finditer(r"=+", lines[i][indent:])]
        header = _cells(lines[i + 1], spans)
        rows, j = [], i + 3
        while j < len(lines) and not RULE.match(lines[j]):
            cells = _cells(lines[j], spans)
            if rows and not cells[0]:  # a continuation line
                rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], cells)]
            elif any(cells):
                rows.append(cells)
            j += 1
        pad = " " * indent
        out += ["", pad + "| " + " | ".join(header) + " |",
                pad + "|" + " --- |" * len(header)]
        out += [pad + "| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
        out.append("")
        i = j + 1
    return "\n".join(out)


def rewrite(text: str, module: str) -> str:
    """A docstring's text with the reST forms above rewritten as Markdown."""
    text = ROLE.sub(lambda m: _role(m, module), text)
    text = _tables(text)
    return re.sub(r"::\n\n", ":\n\n", text)


class RestToMarkdown(griffe.Extension):
    """Rewrites each docstring as :func:`rewrite` says, once griffe has loaded it."""

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            module = obj.module.path if not obj.is_module else obj.path
            obj.docstring.value = rewrite(obj.docstring.value, module)
