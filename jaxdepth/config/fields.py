"""One definition per setting: a dataclass field carries its default and its ``--help`` text,
so that help, default and flag cannot drift apart; a section's ``validate`` method stands
beside its fields.

    batch_size: int = setting(12, "global batch size (split over all devices and processes)")

`jaxdepth.config.flags.define_flags` turns every field of such a dataclass into an absl flag
of the same name, `jaxdepth.config.flags.from_flags` reads them back into an instance.
"""
from __future__ import annotations

import dataclasses


def setting(default, help: str, *, choices=None, required: bool = False, item=None,
            multi: bool = False, lower_bound=None):
    """A dataclass field with its flag's help text.

    default:  immutable (a tuple for a list flag: comma-separated on the command line); None
              for a flag without a default, whose type is then the field's annotation
              (``Optional[int]``);
    choices:  the allowed strings (an enum flag); required: the flag must be given;
    item:     type of a tuple's items (default: that of the default's items, else str);
    multi:    a repeatable string flag (``--x a --x b``), read as a tuple;
    lower_bound: the smallest value a number flag accepts (checked while parsing).
    """
    metadata = {"help": help, "choices": tuple(choices) if choices else None,
                "required": required, "multi": multi, "lower_bound": lower_bound,
                "item": item or (type(default[0]) if isinstance(default, tuple) and default
                                 else str)}
    return dataclasses.field(default=default, metadata=metadata)


def help_of(f: dataclasses.Field) -> str:
    """The help text of a field made by `setting` (its name otherwise)."""
    return f.metadata.get("help", f.name)
