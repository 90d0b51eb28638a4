"""Tracking controllers behind one contract (controllers.base) and a lazy registry."""
