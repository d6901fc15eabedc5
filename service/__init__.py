"""The Fathom service: control core, runtime, offline tools and the `fathom` CLI."""
