"""Whether a stage's input fits its config: the one check of every input, a file or a result in memory.

An input's numbers depend on some sections of the config it was made with
(:data:`_MUST_AGREE`); the stage's config must agree with them, but where the
input's stage was given a key by ``--set`` and this stage is not: that value is
taken over (:func:`agree`). A stage never silently mixes two configs.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

from ..errors import ArtifactError

if TYPE_CHECKING:
    from ..artifacts import Artifact
    from ..config import Config

__all__ = ["agree", "read_input", "provenance_attrs", "OVERRIDES_ATTR", "FILES_ATTR", "NEUTRAL_KEYS"]


#: Config sections an input artifact must agree with, by the stage that made it:
#: what the artifact's numbers depend on. (A design may use other noise or
#: weights than the trajectory was made with; a simulation may not use other
#: noise or weights than its design predicted its cost for.)
_MUST_AGREE = {
    "optimize": ("model", "trajectory"),
    "linearize": ("model", "output", "trajectory", "linearize"),
    "design": ("model", "output", "trajectory", "linearize", "noise", "cost"),
}


#: Keys that cannot change the numbers of a later stage: how optimize searches,
#: not the problem it solves. An artifact stays valid when they change. (Names
#: and units are copied from artifact to artifact, so they must agree.)
NEUTRAL_KEYS = frozenset({"trajectory.starts", "trajectory.max_segments"})

_FIRST_READER = {"model": "optimize", "trajectory": "optimize", "output": "linearize", "linearize": "linearize",
                 "noise": "design", "cost": "design"}


def _flatten(table: Any, prefix: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        return {prefix: table}
    out: dict[str, Any] = {}
    for key, value in table.items():
        out |= _flatten(value, f"{prefix}.{key}")
    return out


#: Where a user who changed a section on purpose should look instead.
_HINTS = {("design", "model"): " (to simulate another plant, use [simulation.plant])",
          ("design", "output"): " (to simulate another plant, use [simulation.plant])"}

#: The root attribute listing the config keys given by ``--set`` to the stage that wrote an
#: artifact (or taken over from its input): a list of dotted keys.
OVERRIDES_ATTR = "config_overrides"


#: The root attribute holding the sha256 of each file the model was read from (a URDF),
#: by its config key: a table ``{"model.urdf": "<hex>"}``, absent when the model reads none.
FILES_ATTR = "model_files"


def provenance_attrs(cfg: Config) -> dict[str, Any]:
    """What an artifact records beside its ``config_toml``: the keys its config got by ``--set``
    and the digests of the model's files."""
    attrs: dict[str, Any] = {OVERRIDES_ATTR: sorted(cfg.overridden)}
    if cfg.model.files:
        attrs[FILES_ATTR] = dict(cfg.model.files)
    return attrs


def _check_files(art: Any, cfg: Config, sections: Sequence[str]) -> None:
    """An ArtifactError if a file behind a key of ``sections`` (a URDF) is not the one the
    input (an artifact or a result) was made from; an input that records no digests is not checked."""
    made = art.attrs.get(FILES_ATTR)
    if made is None:
        return
    if not (isinstance(made, dict) and all(isinstance(v, str) for v in made.values())):
        raise ArtifactError(_where(art), f"its {FILES_ATTR} attribute is not a table of file digests")
    here, current = cfg.model.files, _flatten(cfg.to_dict(), "")
    for key in sorted(made.keys() | here.keys()):
        section = key.split(".")[0]
        if section not in sections or made.get(key) == here.get(key):
            continue
        digest = lambda d: "none" if d is None else d[:12]  # noqa: E731
        raise ArtifactError(_where(art), f"was made from {key} = {_show(current.get('.' + key))} with sha256 "
                                         f"{digest(made.get(key))}, but that file now has sha256 "
                                         f"{digest(here.get(key))} (it changed since): re-run from "
                                         f"`dlqg {_FIRST_READER[section]}`")


def _recorded_overrides(art: Artifact) -> tuple[str, ...]:
    """The keys an artifact's stage was given by ``--set`` (none if it does not say: older files)."""
    keys = art.attrs.get(OVERRIDES_ATTR, [])
    if not (isinstance(keys, list) and all(isinstance(k, str) for k in keys)):
        raise ArtifactError(_where(art), f"its {OVERRIDES_ATTR} attribute is not a list of config keys")
    return tuple(keys)


def _covered(key: str, by: Sequence[str]) -> bool:
    """Whether dotted ``key`` is one of ``by``, inside one (a table set whole) or holds one."""
    return any(key == k or key.startswith(k + ".") or k.startswith(key + ".") for k in by)


def _set_text(key: str, value: Any) -> str:
    """The ``--set`` giving ``key`` its ``value`` (``none``: remove it); JSON scalars and arrays are TOML."""
    import json

    return f"--set {key}={'none' if value is None else json.dumps(value)}"


def _adopt_upstream(art: Artifact, cfg: Config, sections: Sequence[str]) -> Config:
    """``cfg`` with the input artifact's values where its stage was given them by ``--set``.

    The rule, for every key of ``sections`` (what the input's numbers depend on) whose value in
    the artifact differs from ``cfg``'s:

    - the artifact's value came from a ``--set`` (recorded in :data:`OVERRIDES_ATTR`) and this
      stage has no ``--set`` of the key: the artifact's value is taken (a pipeline need not
      repeat an override at every stage; the file's value was what that ``--set`` replaced);
    - else (the file was changed since, or this stage's ``--set`` says otherwise): refused,
      naming the key, both values and the ``--set`` that would agree.
    """
    import copy
    import tomllib

    from ..config import parse_config

    # config_toml is a resolved Config written by to_toml(): its TOML document
    # compares directly with cfg.to_dict(), no need to validate it again
    try:
        made_with = tomllib.loads(art.config_toml)
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise ArtifactError(_where(art), f"its config_toml is not valid TOML ({exc})") from None
    upstream = _recorded_overrides(art)
    current = cfg.to_dict()
    taken: dict[str, Any] = {}
    for section in sections:
        a, b = _flatten(made_with.get(section, {}), section), _flatten(current.get(section, {}), section)
        for key in sorted((a.keys() | b.keys()) - NEUTRAL_KEYS):
            if a.get(key) == b.get(key):
                continue
            if _covered(key, upstream) and not _covered(key, cfg.overridden):
                taken[key] = a.get(key)
                continue
            made, here, hint = _show(a.get(key)), _show(b.get(key)), _HINTS.get((art.stage, section), "")
            first, artifacts = _FIRST_READER[section], _set_text(key, a.get(key))
            if _covered(key, cfg.overridden):  # this stage's --set says otherwise
                same = (f"pass the same {artifacts} as `dlqg {art.stage}` was given" if _covered(key, upstream)
                        else f"pass {artifacts} (the artifact's)")
                raise ArtifactError(_where(art), f"was made with {key} = {made}, but {cfg.source} with --set has "
                                              f"{here}: re-run from `dlqg {first}` with {_set_text(key, b.get(key))}, "
                                              f"or {same}{hint}")
            raise ArtifactError(_where(art), f"was made with {key} = {made}, but {cfg.source} has {here}: re-run from "
                                          f"`dlqg {first}`, or pass {artifacts} to use the artifact's{hint}")
    if not taken:
        return cfg
    doc = copy.deepcopy(current)
    for key, value in taken.items():
        *tables, name = key.split(".")
        table = doc
        for part in tables:
            table = table.setdefault(part, {})
        if value is None:
            table.pop(name, None)
        else:
            table[name] = copy.deepcopy(value)
    return parse_config(doc, source=cfg.source, base_dir=cfg.base_dir,
                        overridden=(*cfg.overridden, *sorted(taken)))


def _where(art: Any) -> Any:
    """How messages name an input: its path, or what a result only in memory is."""
    return getattr(art, "label", None) or art.path


def _show(value: Any) -> str:
    return "(unset)" if value is None else repr(value)


def read_input(
    path: str | Path,
    stage: str,
    cfg: Config,
    require: Sequence[str],
    dims: str = "nmp",
    output: str | Path | None = None,
) -> tuple[Artifact, Config]:
    """Read an input artifact, and the config to go on with: ``cfg`` made to agree with it.

    ``output``, the file the stage will write, must not be the input.

    Every config key the artifact's numbers depend on (:data:`_MUST_AGREE`) must agree with
    ``cfg``, but where the artifact's stage was given the key by ``--set`` and this stage is
    not: its value is taken over (see :func:`_adopt_upstream`). The model dimensions listed
    in ``dims`` (a trajectory has no outputs) must then agree. A stage never silently mixes
    two configs.

    Returns
    -------
    (Artifact, Config)
        The artifact, and the config the stage must use (``cfg`` itself when nothing is taken).
    """
    from ..artifacts import check_output, read_artifact

    if output is not None:
        check_output(output, [path])
    art = read_artifact(path, stage, require)
    return art, agree(art, stage, cfg, require, dims)


def agree(art: Any, stage: str, cfg: Config, require: Sequence[str] = (), dims: str = "nmp") -> Config:
    """The config to go on with from input ``art`` (an artifact or a stage result of ``stage``).

    ``cfg`` made to agree with it, as :func:`read_input` says; ``require``: datasets it must have.

    Raises
    ------
    ArtifactError
        ``art`` is of another stage, lacks a dataset, or was made with another config or model.
    """
    where = _where(art)
    if art.stage != stage:
        raise ArtifactError(where, f"is a '{art.stage}' result, expected a '{stage}' one")
    for name in require:
        if name not in art:
            raise ArtifactError(where, f"missing dataset '{name}'")
    have = {k: int(art.attr(k)) for k in dims}

    def check_dims(c: Config) -> None:
        want = {k: getattr(c, k) for k in dims}
        if have != want:  # said first: another model altogether is the likelier mistake
            fmt = lambda d: ", ".join(f"{k}={v}" for k, v in d.items())  # noqa: E731
            raise ArtifactError(where, f"was made for a model with {fmt(have)}, but {c.source} has {fmt(want)}")

    try:
        adopted = _adopt_upstream(art, cfg, _MUST_AGREE[stage])
    except ArtifactError:
        check_dims(cfg)
        raise
    check_dims(adopted)
    _check_files(art, adopted, _MUST_AGREE[stage])
    return adopted
