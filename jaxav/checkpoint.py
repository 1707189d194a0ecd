"""The one checkpoint module, on orbax-checkpoint: training checkpoints and the shipped
model.

Training checkpoints (``manager``, ``save``, ``latest_step``, ``restore``,
``metadata``) are the steps of an ``ocp.CheckpointManager`` directory::

    DIR/<step>/state   a pytree (model state, optimizer state, ...), StandardSave
    DIR/<step>/meta    small JSON metadata (configuration, data stream position, ...)

Saves are asynchronous and atomic: orbax copies the arrays to the host, returns, and
writes ``DIR/<step>.orbax-checkpoint-tmp`` in the background, renaming it to
``DIR/<step>`` once every item is complete. A process killed mid-save leaves only the
temporary directory, which ``latest_step`` never reports and the next ``manager``
removes; call ``finish(mngr)`` before exiting.

The shipped model (``save_model``, ``load_model``) is a directory that rebuilds the
model without knowing its configuration in advance::

    PATH/model.json    {"format", "model": class path, "config_class": class path,
                        "config": the configuration as JSON, "info": free JSON}
    PATH/params/       nnx.state(model), StandardCheckpointer

Configurations go to JSON with ``config_to_dict`` (nested dataclasses -> dicts, tuples
-> lists) and come back with ``config_from_dict``. Errors are ``CheckpointError``
naming the path and the problem: a missing directory or step, a file that is not a
checkpoint, a stored structure that does not match the target (which names the first
differing entries and their shapes).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import importlib
import json
import os
import pathlib
import shutil
import sys
import typing
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import nnx
from orbax.checkpoint.checkpoint_managers import save_decision_policy

MODEL_FORMAT = 1
MODEL_JSON = "model.json"
PARAMS_DIR = "params"
STATE_ITEM, META_ITEM = "state", "meta"
# Classes load_model may import: the model and its configuration live in this package.
TRUSTED_PACKAGE = "jaxav."
_MAX_LISTED = 5  # differences listed in a structure error


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, or does not fit its target."""


class CorruptCheckpointError(CheckpointError):
    """A checkpoint whose files do not read back (truncated, emptied, overwritten)."""


# What orbax and tensorstore raise for files that do not read back has no common base
# below Exception: ValueError (OUT_OF_RANGE, DATA_LOSS), JSONDecodeError (an emptied
# _METADATA), FileNotFoundError, and a bare Exception for an unreadable array.
_READ_ERRORS = (Exception,)


def _unreadable(where: str | os.PathLike, error: BaseException) -> CorruptCheckpointError:
    first = str(error).strip().splitlines()[0] if str(error).strip() else ""
    first = first.split(" See full TensorStore details")[0]
    return CorruptCheckpointError(f"{where}: unreadable ({type(error).__name__}: {first[:200]})")


def _read(where: str | os.PathLike, read: typing.Callable[[], Any]) -> Any:
    """``read()``, or a ``CorruptCheckpointError`` naming ``where`` when the files do not
    read back, raised outside the ``except`` clause: it holds no reference (cause,
    context) to orbax's failed read, whose abandoned array reads can then be collected
    (``_collect_abandoned_reads``)."""
    try:
        return read()
    except _READ_ERRORS as e:
        error = _unreadable(where, e)
    raise error


@contextlib.contextmanager
def _abandoned_reads_collected() -> typing.Iterator[None]:
    """Around an orbax checkpointer's life: on a ``CorruptCheckpointError``, once the
    checkpointer has closed, ``_collect_abandoned_reads`` before the error propagates."""
    try:
        yield
    except CorruptCheckpointError:
        _collect_abandoned_reads()
        raise


def _collect_abandoned_reads() -> None:
    """A garbage collection that drops what it prints. A failed orbax restore leaves its
    other array reads suspended in an event loop it closes; each, closed at whatever
    garbage collection finds it later, printed an "Exception ignored" traceback from
    inside orbax: thousands of lines after the one-line error of a corrupt model, or in
    the middle of a resumed training. Collected here, most of them are gone before the
    error is reported; reads that orbax's threads release later still print (seen under
    load in the test suite)."""
    hook = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
    try:
        gc.collect()
    finally:
        sys.unraisablehook = hook


# What a failed write raises from orbax and tensorstore (a full disk is a ValueError RESOURCE_EXHAUSTED).
_WRITE_ERRORS = (OSError, ValueError, RuntimeError)


def _unwritable(where: str | os.PathLike, error: BaseException, kept: str) -> CheckpointError:
    first = str(error).strip().splitlines()[0] if str(error).strip() else ""
    first = first if len(first) <= 200 else "..." + first[-200:]  # the reason (e.g. a full disk) comes last
    return CheckpointError(f"{where}: could not be written ({type(error).__name__}: {first}); {kept}")


# ----------------------------------------------------------------------------- configurations


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A (nested, frozen) dataclass configuration as JSON-ready dicts and lists."""
    if not dataclasses.is_dataclass(cfg):
        raise TypeError(f"{type(cfg).__name__} is not a dataclass configuration")
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _tuples(value: Any) -> Any:
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def config_from_dict(cls: type, data: dict[str, Any], where: str = "config") -> Any:
    """The ``cls`` configuration of ``config_to_dict`` output ``data``: nested dicts
    become the field's dataclass (lists of them a ``tuple[Dataclass, ...]`` field),
    other lists become tuples; fields missing from ``data``
    take their defaults. Raises ``CheckpointError`` naming ``where`` and the field for
    an unknown field or a value the dataclass rejects."""
    if not isinstance(data, dict):
        raise CheckpointError(f"{where}: expected an object for {cls.__name__}, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise CheckpointError(f"{where}: {cls.__name__} has no field {unknown[0]!r} (fields: {', '.join(fields)})")
    hints = typing.get_type_hints(cls)
    values = {}
    for name, value in data.items():
        kind = hints[name]
        args = typing.get_args(kind)
        if dataclasses.is_dataclass(kind):
            values[name] = config_from_dict(kind, value, f"{where}.{name}")
        elif typing.get_origin(kind) is tuple and args[1:] == (Ellipsis,) and dataclasses.is_dataclass(args[0]):
            if not isinstance(value, list):
                raise CheckpointError(f"{where}.{name}: expected a list of {args[0].__name__}, got {value!r}")
            values[name] = tuple(config_from_dict(args[0], v, f"{where}.{name}[{i}]") for i, v in enumerate(value))
        else:
            values[name] = _tuples(value)
    try:
        return cls(**values)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: {e}") from e


def _import(path: str, where: str) -> Any:
    """The object ``package.module.Name`` of a trusted module."""
    module, _, name = path.rpartition(".")
    if not path.startswith(TRUSTED_PACKAGE) or not module:
        raise CheckpointError(f"{where}: class {path!r} is not in the {TRUSTED_PACKAGE.rstrip('.')} package")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise CheckpointError(f"{where}: cannot import {path!r} ({e})") from e


def _class_path(obj: Any) -> str:
    cls = type(obj)
    return f"{cls.__module__}.{cls.__qualname__}"


# ----------------------------------------------------------------------------- structure checks


def _entries(tree: Any) -> dict[str, tuple[tuple[int, ...], str]]:
    """``{dotted path: (shape, dtype)}`` of the array leaves of a pytree, with orbax's
    names (dict keys, sequence indices and attribute names joined by dots), so a
    target and the metadata orbax stores for it give the same keys."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        name = ".".join(str(getattr(k, "key", getattr(k, "idx", getattr(k, "name", k)))) for k in path)
        out[name] = (tuple(leaf.shape), str(leaf.dtype))
    return out


def check_structure(where: str, stored: Any, target: Any) -> None:
    """Raises ``CheckpointError`` naming ``where`` when the stored metadata tree and the
    target differ in their entries, shapes or dtypes."""
    have, want = _entries(stored), _entries(target)
    problems = [f"{k} is in the checkpoint but not in the target" for k in sorted(set(have) - set(want))]
    problems += [f"{k} is in the target but not in the checkpoint" for k in sorted(set(want) - set(have))]
    problems += [
        f"{k} has shape {have[k][0]} {have[k][1]} in the checkpoint but {want[k][0]} {want[k][1]} in the target"
        for k in sorted(set(have) & set(want))
        if have[k] != want[k]
    ]
    if problems:
        more = f" (and {len(problems) - _MAX_LISTED} more)" if len(problems) > _MAX_LISTED else ""
        raise CheckpointError(
            f"{where}: the checkpoint does not match the configuration: "
            + "; ".join(problems[:_MAX_LISTED])
            + more
        )


def _abstract(target: Any, sharding: jax.sharding.Sharding | None) -> Any:
    """Shape/dtype structs of ``target`` (arrays or structs), placed with ``sharding``
    when given."""

    def one(x: Any) -> jax.ShapeDtypeStruct:
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding or getattr(x, "sharding", None))

    return jax.tree.map(one, target)


# ----------------------------------------------------------------------------- training checkpoints


def manager(directory: str | os.PathLike, save_every: int, max_to_keep: int = 3) -> ocp.CheckpointManager:
    """A ``CheckpointManager`` on ``directory`` (created if missing) that saves the steps
    divisible by ``save_every`` and no others (orbax's default also saves the first
    step it sees), unless ``save(..., force=True)``; it keeps the last
    ``max_to_keep``, saves asynchronously and removes temporary directories left by
    killed saves."""
    if save_every <= 0 or max_to_keep <= 0:
        raise ValueError(f"save_every={save_every}, max_to_keep={max_to_keep}: must be positive")
    options = ocp.CheckpointManagerOptions(
        save_decision_policy=save_decision_policy.FixedIntervalPolicy(save_every),
        max_to_keep=max_to_keep,
        cleanup_tmp_directories=True,
        enable_async_checkpointing=True,
    )
    handlers = {STATE_ITEM: ocp.StandardCheckpointHandler(), META_ITEM: ocp.JsonCheckpointHandler()}
    return ocp.CheckpointManager(pathlib.Path(directory).absolute(), options=options, item_handlers=handlers)


def latest_step(mngr: ocp.CheckpointManager) -> int | None:
    """The newest finished step, or ``None`` when there is none."""
    return mngr.latest_step()


def save(mngr: ocp.CheckpointManager, step: int, state: Any, metadata: dict[str, Any], force: bool = False) -> bool:
    """Starts saving ``state`` (a pytree of arrays) and the JSON ``metadata`` as ``step``
    when the manager's interval says so or ``force``; returns whether it saves. A save
    that fails (this one, or the asynchronous one before it) is a ``CheckpointError``;
    the steps saved before it stay as they were."""
    args = ocp.args.Composite(**{STATE_ITEM: ocp.args.StandardSave(state), META_ITEM: ocp.args.JsonSave(metadata)})
    try:
        return mngr.save(step, args=args, force=force)
    except _WRITE_ERRORS as e:
        raise _unwritable(pathlib.Path(mngr.directory) / str(step), e, "the checkpoints before it are intact") from e


def finish(mngr: ocp.CheckpointManager) -> None:
    """Waits for the asynchronous save in flight and closes ``mngr``; a ``CheckpointError``
    when that save failed (the steps before it stay as they were)."""
    try:
        mngr.wait_until_finished()
        mngr.close()
    except _WRITE_ERRORS as e:
        raise _unwritable(mngr.directory, e, "the checkpoints before the failed one are intact") from e


def restore(
    mngr: ocp.CheckpointManager, step: int, target: Any, sharding: jax.sharding.Sharding | None = None
) -> tuple[Any, dict[str, Any]]:
    """``(state, metadata)`` of ``step``, the state restored into the structure of
    ``target`` (arrays or ``jax.ShapeDtypeStruct``s; placed with ``sharding`` when
    given, else where the target's leaves are, else on the default device). Raises
    ``CheckpointError`` naming the step directory for a missing step or a structure
    that differs from ``target``."""
    where = pathlib.Path(mngr.directory) / str(step)
    if step not in mngr.all_steps():
        raise CheckpointError(f"{where}: no such checkpoint (steps: {list(mngr.all_steps()) or 'none'})")
    stored = _read(where, lambda: mngr.item_metadata(step)[STATE_ITEM])
    if stored is None:
        raise CorruptCheckpointError(f"{where}/{STATE_ITEM}: missing or unreadable")
    check_structure(str(where), stored.tree, target)
    args = ocp.args.Composite(
        **{STATE_ITEM: ocp.args.StandardRestore(_abstract(target, sharding)), META_ITEM: ocp.args.JsonRestore()}
    )
    out = _read(where, lambda: mngr.restore(step, args=args))
    return out[STATE_ITEM], out[META_ITEM]


def restore_newest(
    mngr: ocp.CheckpointManager, target_of: typing.Callable[[int], Any], sharding: jax.sharding.Sharding | None = None,
) -> tuple[Any, dict[str, Any], int] | None:
    """``(state, metadata, step)`` of the newest step that restores (``restore`` into
    ``target_of(step)``), or ``None`` when no step does. A step whose files do not read
    back is moved aside to ``DIR/<step>.corrupt`` (kept for inspection, out of the
    manager's way) with a warning that names it and why; a step that reads but does not
    fit its target is an error, as in ``restore``."""
    for step in sorted(mngr.all_steps(), reverse=True):
        try:
            state, meta = restore(mngr, step, target_of(step), sharding)
        except CorruptCheckpointError as e:
            where = pathlib.Path(mngr.directory) / str(step)
            aside = where.with_name(f"{step}.corrupt")
            shutil.rmtree(aside, ignore_errors=True)
            where.rename(aside)
            mngr.reload()
            _collect_abandoned_reads()  # the manager held the failed restore's reads until its reload
            warnings.warn(f"{e}; skipped, moved to {aside}", stacklevel=2)
            continue
        return state, meta, step
    return None


def metadata(mngr: ocp.CheckpointManager, step: int) -> dict[str, Any]:
    """The JSON metadata of ``step`` alone (no arrays are read)."""
    if step not in mngr.all_steps():
        raise CheckpointError(f"{pathlib.Path(mngr.directory) / str(step)}: no such checkpoint")
    return mngr.restore(step, args=ocp.args.Composite(**{META_ITEM: ocp.args.JsonRestore()}))[META_ITEM]


# ----------------------------------------------------------------------------- the shipped model


def save_model(
    path: str | os.PathLike, model: nnx.Module, config: Any, info: dict[str, Any] | None = None, overwrite: bool = False
) -> None:
    """Writes ``model`` (``nnx.state``) and its ``config`` (the dataclass its constructor
    ``type(model)(config, rngs=...)`` takes) to the directory ``path``, with free JSON
    ``info`` (training steps, data, ...). The directory is written beside ``path`` and
    renamed into place when complete; an existing ``path`` is an error unless
    ``overwrite``."""
    path = pathlib.Path(path).absolute()
    if path.exists() and not overwrite:
        raise CheckpointError(f"{path}: already exists (pass overwrite=True to replace it)")
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    record = {
        "format": MODEL_FORMAT,
        "model": _class_path(model),
        "config_class": _class_path(config),
        "config": config_to_dict(config),
        "info": info or {},
    }
    try:
        tmp.mkdir(parents=True)
        with ocp.StandardCheckpointer() as checkpointer:
            checkpointer.save(tmp / PARAMS_DIR, nnx.state(model))
        (tmp / MODEL_JSON).write_text(json.dumps(record, indent=2) + "\n")
    except _WRITE_ERRORS as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise _unwritable(path, e, "an earlier model there is unchanged") from e
    if path.exists():
        shutil.rmtree(path)
    tmp.rename(path)


def load_model_record(path: str | os.PathLike) -> dict[str, Any]:
    """The ``model.json`` of a model directory (class paths, configuration, info)."""
    path = pathlib.Path(path)
    if not path.is_dir():
        raise CheckpointError(f"{path}: no such model directory")
    record_path = path / MODEL_JSON
    if not record_path.is_file():
        raise CheckpointError(f"{record_path}: missing; {path} is not a directory written by save_model")
    try:
        record = json.loads(record_path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{record_path}: not valid JSON ({e})") from e
    missing = [k for k in ("format", "model", "config_class", "config") if k not in record]
    if missing:
        raise CheckpointError(f"{record_path}: missing field {missing[0]!r}")
    if record["format"] != MODEL_FORMAT:
        raise CheckpointError(f"{record_path}: format {record['format']!r}, expected {MODEL_FORMAT}")
    return record


def load_config_of_model(path: str | os.PathLike) -> Any:
    """The configuration a model directory was saved with."""
    record = load_model_record(path)
    where = f"{pathlib.Path(path) / MODEL_JSON}: config"
    return config_from_dict(_import(record["config_class"], f"{path}/{MODEL_JSON}"), record["config"], where)


def load_model(path: str | os.PathLike) -> nnx.Module:
    """The model saved by ``save_model`` at ``path``, rebuilt from its recorded class and
    configuration and filled with the stored state (on the default device)."""
    path = pathlib.Path(path).absolute()
    record = load_model_record(path)
    model_cls = _import(record["model"], str(path / MODEL_JSON))
    config = load_config_of_model(path)
    abstract = nnx.eval_shape(lambda: model_cls(config, rngs=nnx.Rngs(0)))
    graphdef, target = nnx.split(abstract)
    params = path / PARAMS_DIR
    if not params.is_dir():
        raise CheckpointError(f"{params}: missing; {path} holds no parameters")
    with _abandoned_reads_collected(), ocp.StandardCheckpointer() as checkpointer:
        stored = _read(params, lambda: checkpointer.metadata(params).item_metadata)
        if stored is None:
            raise CorruptCheckpointError(f"{params}: not an orbax checkpoint")
        check_structure(str(params), stored.tree, target)
        state = _read(params, lambda: checkpointer.restore(params, target))
    # Restored arrays are committed to a device, which jit writes into the program as
    # sharding annotations: uncommitted copies make the loaded model the same program as
    # a freshly built one, so one compilation (and the persistent cache) serves both.
    return nnx.merge(graphdef, jax.tree.map(lambda x: jnp.asarray(np.asarray(x)), state))
