"""absl flags from dataclasses of `setting` fields, and the grouped ``--help`` of bin/.

`define_flags(cls)` defines one flag per field (name, default, help, choices, requiredness from
the field), `from_flags(cls)` reads them back into an instance: so each flag of jaxdepth has
one definition. Every field of the `Config` sections is a training flag of the same name (so
``--batch_size`` sets ``cfg.optim.batch_size``); flagfiles in ``configs/`` are lists of such
flags. Tuple fields take comma-separated values (``--frame_ids=0,-1,1``). Of the training
flags, only `config_from_flags` reads ``FLAGS``.
"""
from __future__ import annotations

import dataclasses
import os
import sys
import textwrap
import typing

from absl import flags, logging

from jaxdepth.config.errors import ConfigError
from jaxdepth.config.fields import help_of
from jaxdepth.config.sections import Config, validate

FLAGS = flags.FLAGS

# one flag per field of every Config section (field names are unique across sections)
_SECTIONS = tuple((f.name, f.default_factory) for f in dataclasses.fields(Config))


def _value_type(cls, f: dataclasses.Field) -> type:
    """The type of a field's values: its default's, or for a None default the annotation's
    (``Optional[int]`` -> int)."""
    if f.default is not None:
        return type(f.default)
    hint = typing.get_type_hints(cls)[f.name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if args else hint


def _define(f: dataclasses.Field, kind: type, fl, module_name: str) -> None:
    name, default, meta = f.name, f.default, f.metadata
    args = dict(flag_values=fl, module_name=module_name, required=meta.get("required", False))
    if meta.get("multi"):
        flags.DEFINE_multi_string(name, None if default is None else list(default), help_of(f),
                                  **args)
    elif meta.get("choices"):
        flags.DEFINE_enum(name, default, list(meta["choices"]), help_of(f), **args)
    elif kind is bool:
        flags.DEFINE_bool(name, default, help_of(f), **args)
    elif kind is int:
        flags.DEFINE_integer(name, default, help_of(f), lower_bound=meta.get("lower_bound"),
                             **args)
    elif kind is float:
        flags.DEFINE_float(name, default, help_of(f), lower_bound=meta.get("lower_bound"),
                           **args)
    elif kind is tuple:
        flags.DEFINE_list(name, None if default is None else [str(v) for v in default],
                          help_of(f), **args)
    else:
        flags.DEFINE_string(name, default, help_of(f), **args)


def _calling_module() -> str:
    """absl's name of the module that called `define_flags` (a script's path for __main__):
    the flags are listed under it (--help groups, --helpfull) as if it had defined them."""
    name = sys._getframe(2).f_globals.get("__name__", "")
    return sys.argv[0] if name == "__main__" else name


def define_flags(cls, fl=FLAGS) -> None:
    """Defines one absl flag per field of the dataclass `cls`, named as the field, with the
    field's default and `setting` help, choices, requiredness and lower bound, owned by the
    calling module (idempotent: a flag already defined is kept)."""
    module_name = _calling_module()
    for f in dataclasses.fields(cls):
        if f.name not in fl:
            _define(f, _value_type(cls, f), fl, module_name)


def from_flags(cls, fl=FLAGS):
    """An instance of the dataclass `cls` from the parsed flags of its fields (tuple and
    repeated fields as tuples, items converted to the field's item type)."""
    kwargs = {}
    for f in dataclasses.fields(cls):
        value = fl[f.name].value
        if isinstance(f.default, tuple) or f.metadata.get("multi"):
            item = f.metadata.get("item") or (int if f.default and isinstance(f.default[0], int)
                                              else str)
            value = _int_tuple(f.name, value) if item is int else tuple(value or ())
        kwargs[f.name] = value
    return cls(**kwargs)


def define_train_flags():
    """Defines one flag per `Config` field (idempotent)."""
    for _, cls in _SECTIONS:
        define_flags(cls)


def _int_tuple(name, values):
    try:
        return tuple(int(v) for v in values)
    except ValueError:
        raise ConfigError(f"--{name}={','.join(values)}: expected integers") from None


def config_from_flags(fl=FLAGS) -> Config:
    """Reads the parsed flags into a validated `Config`."""
    sections = {section: from_flags(cls, fl) for section, cls in _SECTIONS}
    return validate(Config(**sections))


def effective_flags(fl=FLAGS) -> str:
    """The flags of jaxdepth's `Config` as a flagfile (written into the run directory)."""
    lines = []
    for _, cls in _SECTIONS:
        for f in dataclasses.fields(cls):
            v = fl[f.name].value
            if isinstance(v, list):
                v = ",".join(v)
            lines.append(f"--{f.name}={v}")
    return "\n".join(lines) + "\n"


def quiet_library_logs(fl=FLAGS):
    """Orbax logs every save / restore at INFO through absl; show warnings only unless the
    user asked for more with --verbosity."""
    if "verbosity" not in fl or not fl["verbosity"].present:
        logging.set_verbosity(logging.WARNING)


# ------------------------------------------------------------------- grouped --help for bin/

HELP_TOKENS = ("--help", "-help", "-h", "-?", "--helpshort", "-helpshort")
HELPFULL_TOKENS = ("--helpfull", "-helpfull")


def _wrap(text: str, indent: str, width: int = 100) -> str:
    return textwrap.fill(" ".join(text.split()), width=width, initial_indent=indent,
                         subsequent_indent=indent)


def _describe_flag(name: str, fl) -> str:
    """`  --name (default: ...)` and the wrapped help of one absl flag."""
    flag = fl[name]
    default = flag.default_as_str if flag.default_as_str not in (None, "") else "''"
    kind = " (comma-separated list)" if isinstance(flag.value, list) else ""
    return (f"  --{name} (default: {default}){kind}\n"
            + _wrap(flag.help or "", "      "))


def format_grouped_help(usage: str, groups, fl=FLAGS) -> str:
    """The text of a grouped --help: `usage`, then each group's title and its flags.

    groups: [(title, entries)], an entry being an absl flag name, or a (label, text) pair for
    something that is not an absl flag (shown as given).
    """
    parts = [usage.strip(), ""]
    for title, entries in groups:
        parts.append(f"{title}:")
        for entry in entries:
            if isinstance(entry, str):
                parts.append(_describe_flag(entry, fl))
            else:
                label, text = entry
                parts.append(f"  {label}\n" + _wrap(text, "      "))
        parts.append("")
    parts.append("absl's own flags (--flagfile, --verbosity, ...): --helpfull")
    return "\n".join(parts) + "\n"


def own_flag_groups(fl=FLAGS):
    """One group per module that defined flags, absl's modules left out: for a bin/ script
    that defines its flags itself, its flags; titled by the defining module."""
    groups = []
    for module, module_flags in sorted(fl.flags_by_module_dict().items()):
        if module.startswith("absl."):
            continue
        names = sorted({f.name for f in module_flags})
        if names:   # a script's module is named by its path
            title = os.path.basename(module) if module.endswith(".py") else module
            groups.append((title, names))
    return groups


def parse_flags_one_line(argv, fl=FLAGS, prog: str = ""):
    """absl's parse, but a bad flag gives one line (`prog: message`) and exit status 2."""
    prog = prog or _prog(argv)
    try:
        return fl(argv)
    except flags.Error as err:
        print(f"{prog}: {err} (--help lists the flags)", file=sys.stderr)
        sys.exit(2)


def _prog(argv) -> str:
    return os.path.basename(argv[0]) if argv else "jaxdepth"


def grouped_help_parser(usage: str, groups=None, parse=None, fl=FLAGS):
    """A `flags_parser` for `absl.app.run` that gives a bin/ script a grouped --help.

    `--help` (-h, -?, --helpshort) prints `usage` and the script's own flags, grouped, with
    their help text, to stdout and exits 0; `--helpfull` adds absl's flags (absl's full
    listing) and exits 0. Any other command line is parsed by `parse(argv)` (default: absl's
    parse, a bad flag giving one line and exit status 2).

    groups: [(title, [flag name | (label, text)])] or a callable returning that (called at
    --help time); default `own_flag_groups` (the flags of every non-absl module, by module).

    Use in a bin/ script:  ``app.run(main, flags_parser=grouped_help_parser(__doc__))``.
    """
    def parser(argv):
        args = list(argv[1:])
        if "--" in args:
            args = args[:args.index("--")]
        if any(a in HELPFULL_TOKENS for a in args):
            sys.stdout.write(usage.strip() + "\n\n" + fl.get_help() + "\n")
            sys.exit(0)
        if any(a in HELP_TOKENS for a in args):
            chosen = groups() if callable(groups) else groups
            sys.stdout.write(format_grouped_help(usage, chosen or own_flag_groups(fl), fl))
            sys.exit(0)
        return parse(argv) if parse else parse_flags_one_line(argv, fl)

    return parser
