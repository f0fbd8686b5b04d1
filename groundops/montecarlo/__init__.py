"""Descent Monte Carlo at scale (see ``api.py``)."""
