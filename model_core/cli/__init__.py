"""The command line's own commands: `generate` (a reactor for an actor file) and `set-defaults`
(store sampler/cleanup defaults in a checkpoint). `python -m model_core` dispatches to them."""
