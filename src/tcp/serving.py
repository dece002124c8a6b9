"""Compatibility path: the served model lives in :mod:`tcp.online.serving`.

A pyfunc model logged before the move has a code file that runs ``from tcp.serving import TcpCostModel``
(:data:`tcp.online.serving.LEGACY_MODEL_CODES`); it keeps loading and predicting through this module.
"""

from tcp.online.serving import TcpCostModel, log_pyfunc_model

__all__ = ["TcpCostModel", "log_pyfunc_model"]
