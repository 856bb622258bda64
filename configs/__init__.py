"""TOML task presets of mamtp (installed as the package ``mamtp.configs``)."""
