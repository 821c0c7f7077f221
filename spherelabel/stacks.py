"""Named feature stacks with the paper's codes, resolved from one registry.

A stack is a list of 3-channel *groups* (the multi-encoder network gives each group an encoder).
The base codes are the paper's (Table S-feature codes):

    IRZ_raw  raw intensity, range, z
    IRZ      preprocessed intensity, range, Z-inv (the paper's I.R.Z)
    N3       pseudo-RGB from surface normals
    CAP      the paper's curvature κ, "anisotropy" A and planarity P (C.A.P). Its A = (λ3−λ2)/λ3 is
             the usual *linearity*, so the channel is named ``linearity``; the code stays CAP.
    PCA, MNF, ICA   first three components of the nine-channel set IRZ + N3 + CAP

and any concatenation with ``_`` (``IRZ_N3_CAP``, ``IRZ_N3_CAP_PCA``). Names are case-insensitive
and accept the paper's dotted spelling (``I.R.Z``, ``C.A.P``); ``resolve`` gives the canonical name.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import ConfigError

GROUPS: dict[str, tuple[str, str, str]] = {
    "IRZ_raw": ("intensity_raw", "range_raw", "z_raw"),
    "IRZ": ("intensity", "range", "z_inv"),
    "N3": ("n3_r", "n3_g", "n3_b"),
    "CAP": ("curvature", "linearity", "planarity"),
    "PCA": ("pca1", "pca2", "pca3"),
    "MNF": ("mnf1", "mnf2", "mnf3"),
    "ICA": ("ica1", "ica2", "ica3"),
}
"""Base code -> its three channel names, in R, G, B order."""

BASE_SET: tuple[str, ...] = ("IRZ", "N3", "CAP")
"""The nine-channel set the statistical stacks (PCA, MNF, ICA) are fitted on."""

STATISTICAL: frozenset[str] = frozenset({"PCA", "MNF", "ICA"})

RAW_GROUPS: frozenset[str] = frozenset({"IRZ_raw"})
"""Groups in physical units; every other group lies in [0.01, 1] on valid pixels, 0 on void."""

ALL_STACKS: tuple[str, ...] = (
    "IRZ_raw",
    "IRZ",
    "CAP",
    "N3",
    "PCA",
    "MNF",
    "ICA",
    "IRZ_CAP",
    "IRZ_N3",
    "N3_CAP",
    "IRZ_N3_CAP",
    "IRZ_N3_CAP_PCA",
)
"""The stacks the paper evaluates (feature-comparison tables); ``spherelabel project``'s default."""

_BY_KEY = {code.replace("_", "").upper(): code for code in GROUPS}


@dataclass(frozen=True)
class Stack:
    """A resolved stack: canonical ``name`` and its base ``groups`` in order."""

    name: str
    groups: tuple[str, ...]

    @property
    def channels(self) -> list[str]:
        """Channel names in order (3 per group)."""
        return [ch for g in self.groups for ch in GROUPS[g]]

    @property
    def is_raw(self) -> bool:
        return any(g in RAW_GROUPS for g in self.groups)


def valid_codes() -> str:
    """The codes a user may combine, for error messages and ``--help``."""
    return ", ".join(GROUPS)


def resolve(name: str) -> Stack:
    """Parse a stack name (``IRZ_N3_CAP``, ``i.r.z``, ``irz_raw_PCA``) into its base groups.

    Raises ConfigError for an unknown code or a group repeated in one stack.
    """
    tokens = [t for t in name.replace(".", "").strip().split("_")]
    groups: list[str] = []
    i = 0
    while i < len(tokens):
        # a base code may itself hold one "_" (IRZ_raw): try the two-token form first
        pair = "".join(tokens[i : i + 2]).upper()
        if i + 1 < len(tokens) and pair in _BY_KEY and "_" in _BY_KEY[pair]:
            groups.append(_BY_KEY[pair])
            i += 2
            continue
        key = tokens[i].upper()
        if key not in _BY_KEY:
            raise ConfigError(
                f"unknown feature stack {name!r} (code {tokens[i]!r})",
                hint=f"combine these codes with '_': {valid_codes()}",
            )
        groups.append(_BY_KEY[key])
        i += 1
    if len(set(groups)) != len(groups):
        raise ConfigError(f"feature stack {name!r} repeats a group", hint="name each code once")
    return Stack(name="_".join(groups), groups=tuple(groups))


def resolve_all(names: list[str] | tuple[str, ...]) -> list[Stack]:
    """Resolve several stack names, dropping repeats (first occurrence kept)."""
    out: dict[str, Stack] = {}
    for name in names:
        stack = resolve(name)
        out.setdefault(stack.name, stack)
    if not out:
        raise ConfigError("no feature stack requested", hint=f"use codes from {valid_codes()}")
    return list(out.values())


def needed_groups(stacks: list[Stack]) -> list[str]:
    """The base groups to compute for ``stacks``, in registry order (each once)."""
    wanted = {g for s in stacks for g in s.groups}
    return [g for g in GROUPS if g in wanted]
