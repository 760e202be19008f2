"""channel layer."""
__all__: list[str] = []
