"""Every fuzz target, one module per input family; importing this package registers them all."""

from fuzz.targets import can, documents, sick

__all__ = ["can", "documents", "sick"]
