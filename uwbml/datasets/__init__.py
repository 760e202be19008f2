"""Public UWB datasets by name: the catalogue (:mod:`.catalogue`), the file registry with
SHA-256 (``registry.json``, :mod:`.build_registry`) and ``uwbml data list / fetch``
(:mod:`.fetch`, the ``[data]`` extra)."""

__all__: list[str] = []  # the submodules are the API: catalogue, fetch, build_registry
