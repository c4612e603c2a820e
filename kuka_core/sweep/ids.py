"""Content-addressed run ids: a run is named by what determines it, its Scenario.

run_id = the first 16 hex digits (64 bits) of SHA-256 over the scenario as canonical JSON
(msgspec, keys sorted), so the same scenario has the same id in every sweep, on every
machine and backend, and a sweep that is run again finds the runs it already has. (At
64 bits, a collision among a million runs has a chance of about 3e-8.)
"""

from __future__ import annotations

import hashlib

import msgspec

from ..scenario import Scenario

RUN_ID_HEX = 16


def canonical_json(scenario: Scenario) -> bytes:
    """The scenario as JSON with every object's keys sorted (gains given in any order agree)."""
    return msgspec.json.encode(scenario, order="sorted")


def run_id(scenario: Scenario) -> str:
    """The run's id: 16 hex digits of SHA-256(canonical_json(scenario))."""
    return hashlib.sha256(canonical_json(scenario)).hexdigest()[:RUN_ID_HEX]


__all__ = ["RUN_ID_HEX", "canonical_json", "run_id"]
