"""Stage kinds, their contracts, and the spec every stage plugin returns.

A *stage* is one replaceable step of the flow (ARCHITECTURE.md): ``tnud``, ``roi``, ``descriptor``,
``motion``, ``regressor`` (and ``kernel``, the covariance of a GP regressor, Hydra group
``regressor/kernel``). Each is discovered through the ``tcp.stages`` entry-point group: the entry point
names a function that returns a list of :class:`StageSpec`. Built-in stages use the same group.

The contract of each kind is the Protocol in its module (``tcp.stages.tnud.Tnud`` and so on); the
contract test suite (``tests/test_stage_contract.py``) runs over every registered stage of a kind.

:data:`KINDS` and :class:`StageSpec` are defined in :mod:`tcp.core.plugins` (the registry) and re-exported
here, where plugins import them (``from tcp.stages import StageSpec``).
"""

from __future__ import annotations

from tcp.core.plugins import KINDS, StageSpec

__all__ = ["KINDS", "StageSpec"]
