"""The tele-operation link (placeholder while the modules are built)."""

__all__: list[str] = []
