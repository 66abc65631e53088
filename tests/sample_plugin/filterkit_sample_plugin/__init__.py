"""A third-party filterkit plugin package, as docs/plugins.md describes step by step."""
