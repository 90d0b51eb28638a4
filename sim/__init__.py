"""The closed-loop core shared by learning and the scenarios: references and the episode loop.

This floor sits above ``plant/``, ``analysis/`` and ``controllers/`` and below ``learning/``
and ``scenarios/``: it imports only the first three (see ``tests/test_layers.py``).
"""
