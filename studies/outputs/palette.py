"""One colour per thing shown, in every figure, the recording and ``compare``'s plot.

The demonstration is blue as in the paper; the transferred (initial) motion and the refined (best)
motion have a colour each (the paper draws both blue and black; black would vanish on the
recording's dark background). Colours are RGB 0–255 here; :func:`hex_color` gives matplotlib's.
"""

from __future__ import annotations

from collections.abc import Sequence

DEMONSTRATION = (31, 119, 180)  # blue
TRANSFERRED = (235, 130, 20)  # orange: the initial policy, the motion transferred to the target robot
REFINED = (30, 155, 70)  # green: the best refined policy
RELEVANT_VIAPOINT = (220, 40, 40)  # red
IRRELEVANT_VIAPOINT = (150, 150, 150)  # grey
OBSTACLE = (128, 128, 128)  # grey
LOCKED_TIP = (148, 103, 189)  # purple
PROFILE = (0, 0, 0)  # the learned reward profile μ̂ʳ (black in the figures)
TRIALS = (150, 150, 150)  # exploration trials and per-run returns (grey)


def hex_color(rgb: tuple[int, int, int]) -> str:
    """'#rrggbb' of an RGB 0–255 triple (matplotlib's form)."""
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def shade(rgb: Sequence[int], amount: float) -> list[int]:
    """``rgb`` blended towards white by ``amount`` in [0, 1] (0: itself)."""
    return [round(c + (255 - c) * amount) for c in rgb]

# a colour per reward candidate (profiles, rewards, the return's terms): none of the three motions' colours
CANDIDATES = ((148, 103, 189), (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207), (214, 39, 40))
