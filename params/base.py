"""Base class shared by every params section: frozen, no unknown keys."""

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """A frozen params section; an unknown key is a load-time error."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)
