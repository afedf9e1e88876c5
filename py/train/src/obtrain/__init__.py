"""outcome-bottleneck training: the outcome head, its distributions, and bundle export.

PyTorch is the reference implementation of the trainable head only; inference
at decision time runs in the Rust crate ``outcome-head`` (``outcome_bottleneck.Head``).
"""

from obtrain.config import HeadConfig
from obtrain.head import OutcomeHead

__all__ = ["HeadConfig", "OutcomeHead"]
