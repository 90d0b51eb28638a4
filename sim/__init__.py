"""The closed-loop core shared by learning and the scenarios.

References (``references.py``) and the one episode loop (``runner.py``). This floor sits
above ``plant/``, ``analysis/`` and ``controllers/`` and below ``learning/`` and
``scenarios/``: it imports only those three (and ``harness/``), and of ``controllers/`` only
the contract (see ``tests/test_layers.py``).
"""
