"""The built-in search spaces, one TOML file per controller (data only; see tuning.space)."""
