"""NAVSIM in and out: a real NAVSIM install's metric caches and scenes -> our types (``navsim_adapter``, NAVSIM
imported lazily, only there), and synthetic scenes -> a NAVSIM-format dataset (``navsim_export`` with
``openscene_map``, ``openscene_logs``, ``navsim_splits``; NAVSIM itself not needed)."""
