"""Which recorded message a node had as its newest at a tick: the candidates and the search.

Which message a node had as its newest at a tick is not in the bag: the recorder receives it at
another time than the node (DDS delivery; on a loaded machine the recorder lags by up to
0.3 s), and best-effort topics lose messages on either side. Every recorded message stamped
before the tick and within the node's timeouts is a candidate (:class:`InputModel`), the
likeliest first (the latency of the last decided tick); the combination that reproduces the
recorded output is searched for (:func:`search`). That cannot hide a regression: the
candidates are discrete recorded samples, and a changed gain or law leaves none that
reproduces the output (and, while nothing reproduces, the search stops: :class:`Searcher`).
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Callable, Sequence

from .streams import Stream

MAX_EXHAUSTIVE = 4096
"""Candidate combinations of a tick tried one by one when the coordinate descent finds none
that reproduces the recorded output."""
GOOD_ENOUGH = 1e-6
"""A candidate input set that reproduces a recorded output this well (m/s, rad/s; N, rad) is
taken without trying the others: the floor is the float rounding of the tick time."""


class InputModel:
    """Which message of a stream a node had as its newest at its ticks.

    A node's newest input at a tick is stamped before the tick and no older than ``back_ns``
    (its timeouts); a later tick never has an older one. The likeliest is the one the same
    latency (tick − stamp) as at the previous decided tick gives; before the first decision,
    the newest the recorder had received by then.
    """

    def __init__(self, stream: Stream, back_ns: int) -> None:
        self.stream = stream
        self.back_ns = back_ns
        self.last: int | None = None
        self.latency_ns: int | None = None

    def likeliest(self, t_ns: int) -> int | None:
        s = self.stream
        if self.latency_ns is not None:
            i = s.stamped_by(t_ns - self.latency_ns)
        else:
            i = s.received_by(t_ns)
            if i is not None and s.stamp_ns[i] > t_ns:
                i = None
        newest = s.stamped_by(t_ns)
        if i is None:
            i = newest
        if i is not None and self.last is not None:
            i = min(max(i, self.last), newest)
        return i

    def candidates(self, t_ns: int) -> list[int]:
        """The likeliest first, then every other possible one, nearest to it first."""
        s = self.stream
        first = self.likeliest(t_ns)
        if first is None:
            return []
        hi = s.stamped_by(t_ns)
        lo = bisect.bisect_left(s.stamp_ns, t_ns - self.back_ns)
        lo = max(lo - 1, 0, self.last if self.last is not None else 0)
        others = sorted((i for i in range(lo, hi + 1) if i != first),
                        key=lambda i: abs(i - first))
        return [first, *others]

    def decide(self, t_ns: int, index: int) -> None:
        self.last = index
        self.latency_ns = t_ns - self.stream.stamp_ns[index]


class Searcher:
    """The candidate search of one stage (:func:`search`), which stops searching while the
    outputs keep failing to reproduce: with a changed core no candidate can, and trying them
    all at every tick would make a failing evaluation a hundred times slower than a passing
    one. After MISS_STREAK misses in a row only the likeliest inputs are tried, with a full
    search again every RETRY_EVERY ticks (a stretch of inputs the bag lacks ends)."""

    MISS_STREAK = 5
    RETRY_EVERY = 25

    def __init__(self, good_enough: float) -> None:
        self.good_enough = good_enough
        self.misses = 0
        self._since = 0
        self.shortcuts = 0  # ticks evaluated on the likeliest inputs only

    def __call__(self, candidates: Sequence[Sequence[int]],
                 trial: Callable[[tuple[int, ...]], tuple]) -> tuple:
        if self.misses >= self.MISS_STREAK and self._since < self.RETRY_EVERY:
            self._since += 1
            self.shortcuts += 1
            choice = tuple(c[0] for c in candidates)
            result = (choice, *trial(choice))
        else:
            self._since = 0
            result = search(candidates, trial, self.good_enough)
        self.misses = 0 if result[1] <= self.good_enough else self.misses + 1
        return result


def search(candidates: Sequence[Sequence[int]], trial: Callable[[tuple[int, ...]], tuple],
            good_enough: float, rounds: int = 3) -> tuple:
    """Coordinate descent over one candidate list per input: starts at the first of each,
    then tries each list's alternatives with the others fixed, keeping the best, until nothing
    improves (or ``rounds``); then, if nothing reproduced the output, every combination (up to
    MAX_EXHAUSTIVE of them). ``trial(choice)`` returns (score, …); returns (choice, score, …)
    of the best. Stops at once when a score is ``good_enough`` (an exact reproduction)."""
    choice = tuple(c[0] for c in candidates)
    best = trial(choice)
    if best[0] <= good_enough:
        return (choice, *best)
    seen = {choice}
    for _ in range(rounds):
        improved = False
        for d, options in enumerate(candidates):
            for option in options:
                attempt = choice[:d] + (option,) + choice[d + 1:]
                if attempt in seen:
                    continue
                seen.add(attempt)
                result = trial(attempt)
                if result[0] < best[0]:
                    best, choice, improved = result, attempt, True
                    if best[0] <= good_enough:
                        return (choice, *best)
        if not improved:
            break
    size = math.prod(len(c) for c in candidates)
    if size <= MAX_EXHAUSTIVE:  # the descent can get stuck: try every combination
        for attempt in itertools.product(*candidates):
            if attempt in seen:
                continue
            result = trial(attempt)
            if result[0] < best[0]:
                best, choice = result, attempt
                if best[0] <= good_enough:
                    break
    return (choice, *best)
