"""outcome-bottleneck simulation package (``obsim``).

The MuJoCo corpus generator of the two-tier physics stack (objects, scene
prior, RGB-D camera ring, parallel-jaw lift rollouts, analytic margin labels
through the wrench bindings) and the synthetic validation oracle. Modules:

* :mod:`obsim.config`: ``configs/sim/*.toml`` (unknown keys rejected);
* :mod:`obsim.objects`: the procedural corpus and the LIBERO reader;
* :mod:`obsim.scene`, :mod:`obsim.gripper`, :mod:`obsim.rollout`: the MuJoCo tier;
* :mod:`obsim.proposal`: target measure rho, proposal nu, weights;
* :mod:`obsim.generate`, :mod:`obsim.report`: shards (written through :mod:`obdata.dataset`), report;
* :mod:`obsim.synthetic`: the closed-form oracle;
* :mod:`obsim.msg`: the ctypes twins of the decision node's messages;
* :mod:`obsim.sensing_compare`: closed-loop results with sensing on and off;
* :mod:`obsim.cli`: the ``obsim`` command.

obsim imports obdata and the bindings, never obtrain or torch: the sensor node of the closed loop,
which needs both the simulator and the trained encoder, is ``obtrain.closed_loop``
(docs/ARCHITECTURE.md, "Python layers"). Formats: ``docs/dataset.md``; design and measurements:
``docs/sim.md``.
"""

__version__ = "0.1.0"
