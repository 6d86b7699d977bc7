"""Mission files: the schema, its TOML keys, and the builders of vehicle and companion configs."""
