"""The report as one offline HTML page: ``index.html`` beside the report's figures.

No script, stylesheet or font from the network: the page is the report's
markdown rendered to HTML (tables included), each figure an ``<img>`` whose
``src`` is the PNG's name in the same folder, and links to the MLflow runs when
the pipeline passes them. A browser opens it from disk.
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from pathlib import Path

_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.85em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.5em; }
th { background: #eee; }
td { text-align: right; }
td:first-child { text-align: left; }
figure { margin: 1em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
nav a { margin-right: 1em; }
"""


def markdown_to_html(text: str) -> str:
    """CommonMark with tables (markdown-it, no raw HTML passed through)."""
    from markdown_it import MarkdownIt

    return MarkdownIt("commonmark", {"html": False}).enable("table").render(text)


def render_html(
    title: str,
    sections: Sequence[tuple[str, str, Sequence[tuple[str, str]]]],
    links: Mapping[str, str] | None = None,
) -> str:
    """The page: per section ``(heading, markdown, [(figure file name, caption)])``."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    if links:
        parts.append('<nav id="mlflow-runs"><strong>MLflow runs:</strong> ')
        parts += [
            f'<a href="{html.escape(url, quote=True)}">{html.escape(name)}</a>'
            for name, url in links.items()
        ]
        parts.append("</nav>")
    for heading, md, figures in sections:
        parts.append(f"<section><h2>{html.escape(heading)}</h2>")
        parts.append(markdown_to_html(md))
        for name, caption in figures:
            src = html.escape(name, quote=True)
            parts.append(
                f'<figure><img src="{src}" alt="{html.escape(caption, quote=True)}">'
                f"<figcaption>{html.escape(caption)}</figcaption></figure>"
            )
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_html(
    out_dir: Path,
    title: str,
    sections: Sequence[tuple[str, str, Sequence[tuple[str, str]]]],
    links: Mapping[str, str] | None = None,
) -> Path:
    """Write ``out_dir/index.html`` atomically; every figure must be a file in ``out_dir``."""
    from csdw_core.errors import ConfigError
    from csdw_core.io.atomic import write_text_atomic

    out_dir = Path(out_dir)
    for _, _, figures in sections:
        for name, _ in figures:
            if Path(name).name != name or not (out_dir / name).is_file():
                raise ConfigError(
                    f"figure {name!r} is not a file in the report folder", file=out_dir
                )
    return write_text_atomic(
        out_dir / "index.html", render_html(title, sections, links), overwrite=True
    )
