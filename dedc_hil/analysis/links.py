"""How inspect's table and plot show many links: each on its own up to six, groups beyond.

One rule for both, so a table's group is a plot's band: up to `MAX_LINKS_EACH` links every
link is a line of its own (a colour, a table row of pairs); more than that and the links are
shown in groups of `g = max(3, ceil(n / 6))` consecutive links (the Table II links come in
threes; never more than six groups), a plot drawing each group as a band from its smallest to
its largest value with its mean as a line.
"""

from __future__ import annotations

import math

MAX_LINKS_EACH = 6
MIN_GROUP = 3


def link_groups(n_links: int) -> list[range] | None:
    """Consecutive groups of 0-based link indices, or None when every link shows on its own."""
    if n_links <= MAX_LINKS_EACH:
        return None
    size = max(MIN_GROUP, math.ceil(n_links / MAX_LINKS_EACH))
    return [range(start, min(start + size, n_links)) for start in range(0, n_links, size)]


def group_label(links: range) -> str:
    """'links 4-6' (counting from 1), 'link 7' for a group of one."""
    first, last = links.start + 1, links.stop
    return f"link {first}" if first == last else f"links {first}-{last}"
