"""A small document model rendered to Markdown and to self-contained HTML.

Studies build their report once, as blocks, and write both forms: the
Markdown for reading in a repository, the HTML with figures embedded (base64)
for sending around.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Document", "fmt"]


def fmt(x, digits: int = 4) -> str:
    """A number for a table: ``g`` format, ``—`` for None, lists bracketed."""
    if x is None:
        return "—"
    if isinstance(x, bool) or type(x).__name__ == "bool_":  # (numpy's too)
        return "yes" if x else "no"
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(fmt(v, digits) for v in x) + "]"
    if isinstance(x, (int,)) and not isinstance(x, bool):
        return str(x)
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if v != v:
        return "—"  # (no number: as None, and as null in summary.json)
    return f"{v:.{digits}g}"


@dataclass
class Document:
    """Blocks of a report: headings, paragraphs, lists, tables, code, images."""

    title: str
    blocks: list = field(default_factory=list)

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def ul(self, items) -> None:
        self.blocks.append(("ul", [str(i) for i in items]))

    def table(self, headers, rows) -> None:
        self.blocks.append(("table", [str(h) for h in headers], [[str(c) for c in r] for r in rows]))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    def img(self, path: str, caption: str) -> None:
        self.blocks.append(("img", path, caption))

    # ------------------------------------------------------------------ render
    def to_markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out += ["#" * (b[1] + 1) + " " + b[2], ""]
            elif kind == "p":
                out += [b[1], ""]
            elif kind == "ul":
                out += [f"- {i}" for i in b[1]] + [""]
            elif kind == "table":
                out.append("| " + " | ".join(b[1]) + " |")
                out.append("|" + "---|" * len(b[1]))
                out += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in b[2]]
                out.append("")
            elif kind == "code":
                out += ["```", b[1], "```", ""]
            elif kind == "img":
                out += [f"![{b[2]}]({b[1]})", "", f"*{b[2]}*", ""]
        return "\n".join(out)

    def to_html(self, base: Path) -> str:
        esc = html.escape
        body = [f"<h1>{esc(self.title)}</h1>"]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                body.append(f"<h{b[1] + 1}>{esc(b[2])}</h{b[1] + 1}>")
            elif kind == "p":
                body.append(f"<p>{_inline(b[1])}</p>")
            elif kind == "ul":
                body.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b[1]) + "</ul>")
            elif kind == "table":
                head = "".join(f"<th>{_inline(h)}</th>" for h in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in b[2])
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
            elif kind == "code":
                body.append(f"<pre>{esc(b[1])}</pre>")
            elif kind == "img":
                data = base64.b64encode((base / b[1]).read_bytes()).decode()
                body.append(
                    f"<figure><img src='data:image/png;base64,{data}' alt='{esc(b[2])}'>"
                    f"<figcaption>{esc(b[2])}</figcaption></figure>"
                )
        style = (
            "body{font-family:system-ui,sans-serif;max-width:72em;margin:2em auto;padding:0 1em;line-height:1.4}"
            "table{border-collapse:collapse;margin:1em 0;font-size:90%}td,th{border:1px solid #bbb;padding:3px 7px}"
            "th{background:#eee}img{max-width:100%}pre{background:#f6f6f6;padding:.6em;overflow-x:auto}"
            "figcaption{font-style:italic;color:#444}"
        )
        return (
            f"<!doctype html><html><head><meta charset='utf-8'><title>{esc(self.title)}</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n"
        )

    def write(self, folder: Path, stem: str = "report") -> tuple[Path, Path]:
        folder = Path(folder)
        md = folder / f"{stem}.md"
        ht = folder / f"{stem}.html"
        md.write_text(self.to_markdown())
        ht.write_text(self.to_html(folder))
        return md, ht


def _inline(text: str) -> str:
    """Escape, then render `code` and **bold** spans."""
    import re

    s = html.escape(text)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", s)
    return s
