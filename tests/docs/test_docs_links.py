"""Every relative link and image on the pages (README.md and docs/**/*.md) resolves: the file exists, and an
``#anchor`` names a heading of the page it points to, by GitHub's rule for turning a heading into an anchor."""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
INLINE_CODE = re.compile(r"(`+).*?\1", re.DOTALL)
#: ``[text](target)`` and ``![alt](target)``, the target up to a space (a title may follow) or the closing bracket.
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HTML_SOURCE = re.compile(r"<(?:img|a)\s[^>]*?(?:src|href)=\"([^\"]+)\"", re.IGNORECASE)
HEADING = re.compile(r"^#{1,6}\s+(.+?)\s*#*\s*$", re.MULTILINE)
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)  # http:, https:, mailto:, ...


def pages(root: Path = ROOT) -> list[Path]:
    """:return: README.md and every Markdown page under docs/"""
    return [root / "README.md", *sorted((root / "docs").glob("**/*.md"))]


def slug(heading: str) -> str:
    """
    GitHub's anchor for a heading: its rendered text in lower case, every character dropped that is not a letter,
    a mark, a digit, a connector (``_``), a space or a hyphen, and each space made a hyphen.

    :param heading: the heading's Markdown, without the leading ``#``
    """
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text stays, its target goes
    text = text.replace("`", "").lower()
    kept = "".join(
        character
        for character in text
        if character in " -" or unicodedata.category(character)[0] in "LMN" or unicodedata.category(character) == "Pc"
    )
    return kept.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """:return: the anchors of a page's headings, a repeated one numbered as GitHub numbers it (``x``, ``x-1``)"""
    found: set[str] = set()
    for heading in HEADING.findall(FENCE.sub("", page.read_text())):
        base = slug(heading)
        name, repeat = base, 0
        while name in found:
            repeat += 1
            name = f"{base}-{repeat}"
        found.add(name)
    return found


def links(page: Path) -> list[str]:
    """:return: the targets of a page's links and images, outside code"""
    text = INLINE_CODE.sub("", FENCE.sub("", page.read_text()))
    return LINK.findall(text) + HTML_SOURCE.findall(text)


def broken_links(root: Path = ROOT) -> list[str]:
    """:return: ``page: target: why`` for every relative link that does not resolve"""
    problems = []
    for page in pages(root):
        for target in links(page):
            if EXTERNAL.match(target):
                continue
            path, _, anchor = target.partition("#")
            destination = (page.parent / path).resolve() if path else page
            where = f"{page.relative_to(root)}: {target}"
            if not destination.exists():
                problems.append(f"{where}: no such file")
            elif anchor and destination.suffix == ".md" and anchor not in anchors(destination):
                problems.append(f"{where}: no heading with this anchor in {destination.relative_to(root)}")
    return problems


def test_every_link_on_the_pages_resolves():
    assert len(pages()) >= 3
    assert sum(len(links(page)) for page in pages()) > 20  # the pages do link: a parser that finds none fails here
    problems = broken_links()
    assert not problems, "links that do not resolve:\n" + "\n".join(problems)


def test_slugs_follow_github():
    assert slug("Cart-pole swing-up without the end stops (v1)") == "cart-pole-swing-up-without-the-end-stops-v1"
    assert slug("Fig. 1a: the SNR falls with N, and so does learning") == (
        "fig-1a-the-snr-falls-with-n-and-so-does-learning"
    )
    assert slug("First study: the fine 5 × 8 × 5 × 9 grid (1 800 parameters)") == (
        "first-study-the-fine-5--8--5--9-grid-1-800-parameters"
    )
    assert slug("`SNRCallback` and `sb3_wp.snr`") == "snrcallback-and-sb3_wpsnr"
    assert slug("WP vs PPO and ARS") == "wp-vs-ppo-and-ars"


def test_a_broken_link_a_missing_file_and_a_missing_anchor_are_reported(tmp_path):
    (tmp_path / "docs" / "figures").mkdir(parents=True)
    (tmp_path / "docs" / "figures" / "a.png").write_bytes(b"")
    page = "# Page\n\n## A section\n\n## A section\n\n```bash\n# not a heading\n```\n"
    (tmp_path / "docs" / "PAGE.md").write_text(page)
    (tmp_path / "README.md").write_text(
        "[good](docs/PAGE.md#a-section) [repeat](docs/PAGE.md#a-section-1) ![img](docs/figures/a.png) "
        "[web](https://example.org/x.md) [here](#readme) `[code](nowhere.md)`\n\n# Readme\n\n"
        "[gone](docs/GONE.md) ![lost](docs/figures/b.png) [bad anchor](docs/PAGE.md#not-a-heading) "
        "[code heading](docs/PAGE.md#not-a-heading-1) [self](#nothing)\n"
    )
    assert broken_links(tmp_path) == [
        "README.md: docs/GONE.md: no such file",
        "README.md: docs/figures/b.png: no such file",
        "README.md: docs/PAGE.md#not-a-heading: no heading with this anchor in docs/PAGE.md",
        "README.md: docs/PAGE.md#not-a-heading-1: no heading with this anchor in docs/PAGE.md",
        "README.md: #nothing: no heading with this anchor in README.md",
    ]
