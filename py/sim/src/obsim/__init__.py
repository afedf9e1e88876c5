"""outcome-bottleneck simulation package (``obsim``).

The MuJoCo corpus generator, the synthetic oracle, and the closed-loop sensor
node arrive with their issues; this package currently only reserves the name
and its installation path (``make`` installs it editable into ``.venv``).
"""
