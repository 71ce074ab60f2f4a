"""Counterbalancing: Williams squares, permutation cycles, and how a participant's slot picks orders.

A cohort's design has several *factors*: the order of its blocks, and the order of conditions in each
block. Each factor has a finite list of orders (its rows), from :func:`factor_orders`. A participant's
slot (0, 1, 2, ... within the cohort) picks one row of every factor through :func:`rows_for_sequence`,
so that

* the cohort's sequences ``slot mod K`` (``K`` the product of the factors' row counts) are handed out
  in a cycle, and after any number of enrolments their use counts differ by at most one;
* each factor on its own is balanced too: after any number of slots, its rows' counts differ by at
  most one;
* every combination of rows appears once in each cycle of ``K`` slots.

Everything random derives from the study seed through SHA-256, so a study's allocation can be
recomputed exactly from its seed, on any machine.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import random
from collections.abc import Sequence

from server.protocols.schema import Counterbalance


def williams_square(n: int) -> list[tuple[int, ...]]:
    """The rows of a Williams balanced Latin square on ``n`` conditions.

    Every condition appears once in each position and, across rows, immediately follows every other
    condition equally often (first-order carry-over balance). Even ``n`` needs ``n`` rows; odd ``n``
    needs ``2n`` (the square and its mirror image).

    Args:
        n: Number of conditions, at least 1.

    Returns:
        Rows, each a permutation of ``range(n)``.
    """
    if n < 1:
        raise ValueError(f"a Williams square needs at least one condition, got {n}")
    first = [0]
    low, high = 1, n - 1
    take_low = True
    while len(first) < n:
        if take_low:
            first.append(low)
            low += 1
        else:
            first.append(high)
            high -= 1
        take_low = not take_low
    rows = [tuple((c + shift) % n for c in first) for shift in range(n)]
    if n % 2 == 1 and n > 1:
        rows += [tuple(reversed(row)) for row in rows]
    return rows


def derived_rng(seed: int, *parts: object) -> random.Random:
    """A generator fixed by the study seed and a path of names (cohort, factor, participant...)."""
    key = "|".join([str(int(seed)), *map(str, parts)]).encode()
    return random.Random(int.from_bytes(hashlib.sha256(key).digest()[:8], "big"))


def factor_orders(order: Counterbalance, n: int, rng: random.Random) -> list[tuple[int, ...]]:
    """The rows of one factor: orders of ``range(n)`` that the scheme hands out in turn.

    Williams rows and the ``n!`` permutations are shuffled by ``rng`` (so which participant gets which
    order is random but reproducible); ``fixed`` is the single identity order.
    """
    if order.scheme == "fixed" or n == 1:
        return [tuple(range(n))]
    if order.scheme == "fixed_first":
        head = tuple(range(order.first))
        tail_scheme = Counterbalance(scheme=order.then)
        tails = factor_orders(tail_scheme, n - order.first, rng)
        return [head + tuple(order.first + i for i in tail) for tail in tails]
    if order.scheme == "williams":
        rows = williams_square(n)
    else:  # random_permutations
        rows = list(itertools.permutations(range(n)))
    rng.shuffle(rows)
    return rows


def sequence_count(sizes: Sequence[int]) -> int:
    """Number of distinct sequences of a design whose factors have ``sizes`` rows."""
    return math.prod(sizes)


def rows_for_sequence(sequence: int, sizes: Sequence[int]) -> list[int]:
    """The row of every factor for one sequence number.

    Factor f's row is ``(s_f + s_f // lcm(P_{f-1}, K_f)) mod K_f`` with ``s_f = sequence mod P_f``,
    ``K_f`` its row count and ``P_f`` the product of the first f counts. Over ``P_f`` consecutive
    sequences the first f factors take every combination once, and every factor cycles through its
    rows in runs that are whole cycles, which keeps each one balanced at every prefix.

    Args:
        sequence: A non-negative sequence number (a participant's slot, or the slot mod the count).
        sizes: Row counts of the factors, each at least 1.
    """
    if sequence < 0:
        raise ValueError(f"sequence must be non-negative, got {sequence}")
    rows = []
    previous = 1
    for size in sizes:
        if size < 1:
            raise ValueError(f"every factor needs at least one row, got sizes {list(sizes)}")
        period = previous * size
        local = sequence % period
        rows.append((local + local // math.lcm(previous, size)) % size)
        previous = period
    return rows
