"""The shipped column mappings of ``host import`` (TOML files; see ``pneumarc.importer.mapping``)."""
