"""Built-in scenario files (TOML); list them with `fleet scenarios`."""
