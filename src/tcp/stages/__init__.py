"""Stage kinds, their contracts, and the spec every stage plugin returns.

A *stage* is one replaceable step of the flow (ARCHITECTURE.md): ``tnud``, ``roi``, ``descriptor``,
``motion``, ``regressor`` (and ``kernel``, the covariance of a GP regressor, Hydra group
``regressor/kernel``). Each is discovered through the ``tcp.stages`` entry-point group: the entry point
names a function that returns a list of :class:`StageSpec`. Built-in stages use the same group.

The contract of each kind is the Protocol in its module (``tcp.stages.tnud.Tnud``, ``tcp.stages.roi.Roi``,
``tcp.stages.descriptor.Descriptor`` and, for ``trainable = True``, ``TrainableDescriptor``,
``tcp.stages.motion.Motion``, ``tcp.stages.regressor.Regressor``, ``tcp.gp.kernels.Kernel``). Every member is
declared there, the optional capabilities too (with a neutral value for a stage without them), and
registration refuses a stage that lacks one, naming it (:func:`tcp.core.plugins.check_stage_class`); code
that uses a stage reads its members directly. The plugin kit :mod:`tcp.testing` checks a stage against its
kind's contract (``tests/test_stage_contract.py`` runs it over every registered stage).

:data:`KINDS`, :class:`KindSpec` and :class:`StageSpec` are defined in :mod:`tcp.core.plugins` (the registry;
:data:`tcp.core.plugins.KIND_SPECS` and :func:`tcp.core.plugins.register_kind` add a kind) and re-exported
here, where plugins import them (``from tcp.stages import StageSpec``).
"""

from __future__ import annotations

from tcp.core.plugins import KINDS, KindSpec, StageSpec

__all__ = ["KINDS", "KindSpec", "StageSpec"]
