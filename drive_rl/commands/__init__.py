"""The command layer: each ``drive-rl`` command composes the training layer and the recording
side (``viz``), which never import each other.

``cli.py`` parses the arguments and calls one of these; nothing here parses. ``train`` (and
``quickstart``), ``evaluate``, ``replay``, ``scenario``; ``table`` formats the eval table and
``recording`` builds the hooks and sinks a run records with.
"""
