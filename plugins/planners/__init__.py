"""Planners: the global layer above the local servo (see ``base.py``)."""
