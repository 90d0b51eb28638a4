"""The closed-loop core shared by learning and the scenarios.

References (``references.py``), the one episode loop (``runner.py``) and what the command
lines share (``commands.py``). This floor sits above ``plant/``, ``analysis/`` and
``controllers/`` and below ``learning/`` and ``scenarios/``: it imports only the first three,
and of ``controllers/`` only the contract (see ``tests/test_layers.py``).
"""
