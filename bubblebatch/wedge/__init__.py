"""Wedges: one shot run with several settings side by side, each variant an ordinary run folder,
the variants fanned out over Dask distributed (`bubblebatch.fanout`)."""
