"""Stage kinds, their contracts, and the spec every stage plugin returns.

A *stage* is one replaceable step of the flow (ARCHITECTURE.md): ``tnud``, ``roi``, ``descriptor``,
``motion``, ``regressor`` (and ``kernel``, the covariance of a GP regressor, Hydra group
``regressor/kernel``). Each is discovered through the ``tcp.stages`` entry-point group: the entry point
names a function that returns a list of :class:`StageSpec`. Built-in stages use the same group.

The contract of each kind is the Protocol in its module (``tcp.stages.tnud.Tnud`` and so on); the
contract test suite (``tests/test_stage_contract.py``) runs over every registered stage of a kind.
"""

from __future__ import annotations

from dataclasses import dataclass

# kind -> Hydra config group
KINDS: dict[str, str] = {
    "tnud": "tnud",
    "roi": "roi",
    "descriptor": "descriptor",
    "motion": "motion",
    "regressor": "regressor",
    "kernel": "regressor/kernel",
}


@dataclass(frozen=True)
class StageSpec:
    """What a plugin declares for one stage.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    name : str
        The option name in its Hydra group (``descriptor=<name>``).
    config : type
        A dataclass: the stage's structured config. Its ``_target_`` field names the class or function
        that builds the stage from the other fields. Defaults live here, beside the code.
    description : str
        One line shown by ``tcp plugins``.
    """

    kind: str
    name: str
    config: type
    description: str = ""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"stage kind {self.kind!r} is unknown; allowed kinds: {sorted(KINDS)}")
        if not self.name or not self.name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"stage name {self.name!r} must be a non-empty identifier (letters, digits, _ or -)")
        if "_target_" not in getattr(self.config, "__dataclass_fields__", {}):
            raise ValueError(f"stage {self.kind}/{self.name}: config {self.config!r} must be a dataclass with a _target_ field")
