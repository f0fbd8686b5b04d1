"""Hypothesis settings shared by the fuzz tests: reproducible (derandomized, no example
database), no deadline (the machine is shared), budget from ``GROUNDOPS_FUZZ_EXAMPLES``."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

EXAMPLES = int(os.environ.get("GROUNDOPS_FUZZ_EXAMPLES", "200"))
"""Examples per property in CI (``groundops bench fuzz`` runs 100,000 cases)."""


def fuzz_settings(max_examples: int = EXAMPLES) -> settings:
    """Settings for one property with this many examples."""
    return settings(max_examples=max_examples, derandomize=True, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                    print_blob=False)
