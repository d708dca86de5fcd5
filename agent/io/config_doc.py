"""The config described: `agent config` (the keys a crew sets for a site) and
`agent config --all` (every key), both written from the schema's own metadata
(`agent.io.config`: each field's doc, choices and `user` mark)."""

from __future__ import annotations

import dataclasses

import yaml

from agent.io.config import Config, _type_of

_HEADER = [
    "# Units: metres, seconds, m/s; positions are local east/north metres about",
    "# site.origin (WGS84); wind vectors point where the air moves TOWARD.",
]


def _default(f: dataclasses.Field):
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def _has_user(cls) -> bool:
    """Whether the section (a dataclass) holds a user-facing key."""
    return any(_has_user(_type_of(cls, f.name)) if dataclasses.is_dataclass(
        _type_of(cls, f.name)) else f.metadata.get("user", False)
        for f in dataclasses.fields(cls))


def _scalar(value) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=10_000).strip().removesuffix(
        "\n...").strip()


def _walk(cls, indent: int, every: bool, out: list[str]) -> None:
    """The keys of section `cls` (user-facing ones first; with `every`, then the tuning
    ones under their own comment), one line each: `key: default  # doc [choices]`."""
    pad = "  " * indent
    user, tuning = [], []
    for f in dataclasses.fields(cls):
        typ = _type_of(cls, f.name)
        is_user = _has_user(typ) if dataclasses.is_dataclass(typ) else f.metadata.get("user")
        (user if is_user else tuning).append((f, typ))
    groups = [user, tuning] if every else [user]
    for group in groups:
        if group is tuning and tuning and user:
            out.append("" if indent == 0 else f"{pad}# tuning: keep the defaults unless you "
                       "know why")
            if indent == 0:
                out.append("# ---- tuning: the sections a crew keeps at their defaults ----")
        for f, typ in group:
            doc = f.metadata.get("doc", "")
            if dataclasses.is_dataclass(typ):
                if indent == 0:
                    out.append("")
                out.append(f"{pad}{f.name}:  # {doc}")
                _walk(typ, indent + 1, every, out)
                continue
            choices = f.metadata.get("choices")
            extra = f" [{' | '.join(map(str, choices))}]" if choices else ""
            out.append(f"{pad}{f.name}: {_scalar(_default(f))}  # {doc}{extra}")


def describe_yaml(every: bool = False) -> str:
    """A commented YAML document that is itself a valid config at the defaults
    (`agent config > site.yaml`): the user-facing keys, one line each with its meaning and
    unit; `every`: every key, each section's tuning keys in their own block."""
    if every:
        out = ["# gasleak-agent site config: every key with its default (`agent config "
               "--all`).", *_HEADER,
               "# Each section lists the keys a crew sets for a site, then its tuning keys;",
               "# delete what you keep at its default."]
    else:
        out = ["# gasleak-agent site config (`agent config`): the keys a crew sets for a "
               "site,", "# at their defaults.", *_HEADER,
               "# Set at least site.origin, site.east_m and site.north_m. Every other key",
               "# (the model's, the wind law's, the flight's tuning) keeps its default;",
               "# `agent config --all` lists them, and any of them may be set here too."]
    _walk(Config, 0, every, out)
    return "\n".join(out) + "\n"


def describe() -> str:
    """Every key with its default and meaning, one `key = default  # doc` line each."""
    lines = []

    def walk(cls, prefix):
        for f in dataclasses.fields(cls):
            typ = _type_of(cls, f.name)
            key = f"{prefix}{f.name}"
            if dataclasses.is_dataclass(typ):
                walk(typ, key + ".")
                continue
            lines.append(f"{key} = {_default(f)!r}  # {f.metadata.get('doc', '')}")

    walk(Config, "")
    return "\n".join(lines)
