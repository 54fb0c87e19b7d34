"""Independent verification of solutions (diffrax re-integration, boundary checks, cost)."""

from ._verify import Verification, verify

__all__ = ["Verification", "verify"]
