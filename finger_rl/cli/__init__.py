"""The cli layer: the `finger-rl` command (app.py), its hand flags (hand.py), the main job of
`make run` (mainjob.py) and `python -m finger_rl.cli.robustness` (robustness.py)."""
