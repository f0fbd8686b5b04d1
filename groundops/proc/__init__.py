"""The procedure engine: language, runner, backends, as-run log (see ``api.py``)."""
