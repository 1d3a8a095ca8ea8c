"""Every relative link in README.md and docs/*.md resolves: the file exists and, for a link
to a heading (``file.md#anchor``), the heading does.

Hand-written (a few regular expressions) because the link checkers on the registry either
fetch external URLs or need a Node/Ruby tool chain; only relative links are checked here,
offline. Anchors follow GitHub's rule for headings: lower case, punctuation dropped, spaces
turned into hyphens, a repeated heading gets ``-1``, ``-2``, ...
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$", re.M)


def github_anchor(heading: str) -> str:
    """The id GitHub gives a markdown heading (before de-duplication)."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text stays
    text = text.replace("`", "").replace("*", "").lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(markdown: str) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for heading in HEADING.findall(FENCE.sub("", markdown)):
        base = github_anchor(heading)
        n = seen.get(base, 0)
        out.add(base if n == 0 else f"{base}-{n}")
        seen[base] = n + 1
    return out


def broken_links(path: Path) -> list[str]:
    """``"FILE: TARGET (why)"`` for each relative link of the markdown file ``path`` that does
    not resolve; links with a scheme (http:, mailto:, ...) are not checked."""
    text = INLINE_CODE.sub("", FENCE.sub("", path.read_text(encoding="utf-8")))
    bad = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            bad.append(f"{path.name}: {target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest.read_text(encoding="utf-8")):
            bad.append(f"{path.name}: {target} (no such heading in {dest.name})")
    return bad


def test_every_relative_link_of_the_readme_and_the_docs_resolves():
    files = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    assert len(files) > 5
    bad = [b for f in files for b in broken_links(f)]
    assert bad == []


def test_the_check_reports_a_missing_file_and_a_missing_heading(tmp_path):
    (tmp_path / "other.md").write_text("# Title\n\n## The `moldsim sweep` (issue 3): x/y\n\n## Same\n\n## Same\n")
    doc = tmp_path / "doc.md"
    doc.write_text(
        "[ok](other.md) [ok](other.md#the-moldsim-sweep-issue-3-xy) [ok](other.md#same-1) [ok](#here)\n"
        "[web](https://example.org/nowhere.md) `[in code](gone.md)`\n"
        "```\n[in a block](gone.md)\n```\n"
        "## Here\n"
        "[bad](gone.md) ![bad](figures/none.png) [bad](other.md#same-2) [bad](#nowhere)\n")
    assert broken_links(doc) == [
        "doc.md: gone.md (no such file)",
        "doc.md: figures/none.png (no such file)",
        "doc.md: other.md#same-2 (no such heading in other.md)",
        "doc.md: #nowhere (no such heading in doc.md)",
    ]
