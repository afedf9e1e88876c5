"""outcome-bottleneck training: the outcome head, its distributions, and bundle export.

PyTorch is the reference implementation of the trainable head only; inference
at decision time runs in the Rust crate ``outcome-head`` (``outcome_bottleneck.Head``).

The core (head, encoder, loss, data, fit, export, calibrate, score, sensing, acquisition) imports
obdata and the bindings, never obsim or MuJoCo; ``obtrain.closed_loop`` (the sensor node),
``obtrain.experiments`` and ``obtrain.cli`` sit above both packages (docs/ARCHITECTURE.md,
"Python layers").
"""

from obtrain.config import HeadConfig
from obtrain.head import OutcomeHead

__all__ = ["HeadConfig", "OutcomeHead"]
