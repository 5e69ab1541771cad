"""`tar-gcs models install|list|verify|export`: the model files.

install: fetch the embedded defaults into the cache dir (fast no-op when present and verified).
list:    show each model in use: role, state, size, path, source.
verify:  checksum (defaults) + load + interface check of each model; exit 2 if any fails.
export:  `--from-dir DIR [--out OUT]`: a Hugging Face DINOv2 or SAM checkpoint directory -> ONNX files the
         default path runs, each checked against torch (needs the torch extra); prints the settings to use.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from server.pipeline.errors import ModelError, one_line
from server.pipeline.model_install import install_models
from server.pipeline.models import (
    INT8_FILES,
    ROLES,
    SOURCES,
    default_file,
    models_dir,
    resolve_model_paths,
    verify_models,
)
from server.settings import ModelSettings, load_settings


def register(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    for name, text in (
        ("install", "download, verify and store the default model files"),
        ("list", "list the model files in use"),
        ("verify", "check each model file (checksum, loads, right inputs/outputs)"),
    ):
        p = sub.add_parser(name, help=text, description=text)
        p.add_argument("--config", type=Path, default=None, help="settings YAML (default: env vars only)")
        p.add_argument("--dir", type=Path, default=None, help="model cache dir (overrides the settings)")
    text = "write a Hugging Face DINOv2 or SAM checkpoint as ONNX files, checked against torch"
    p = sub.add_parser("export", help=text, description=text)
    p.add_argument("--from-dir", type=Path, required=True, metavar="DIR", help="a save_pretrained dir")
    p.add_argument("--out", type=Path, default=None, metavar="OUT", help="where to write (default: DIR/onnx)")


def run(args: argparse.Namespace) -> int:
    try:
        if args.action == "export":
            return _export(args)
        settings = _settings(args)
        if args.action == "install":
            install_models(models_dir(settings), progress=lambda msg: print(msg, file=sys.stderr, flush=True))
            return 0
        if args.action == "list":
            return _list(settings)
        return _verify(settings)
    except (ModelError, ValueError) as exc:
        print(f"tar-gcs models {args.action}: {one_line(exc)}", file=sys.stderr)
        return 2


def _export(args: argparse.Namespace) -> int:
    from server.pipeline.torch_backend import import_torch

    import_torch()  # before anything else: without the extra, say so and nothing more
    from server.pipeline.torch_backend.export import export_checkpoint

    out = args.out if args.out is not None else Path(args.from_dir) / "onnx"
    done = export_checkpoint(args.from_dir, out, progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    print("use them with these settings (models section):")
    for e in done:
        print(f"  {e.setting}: {e.path}")
    return 0


def _settings(args: argparse.Namespace) -> ModelSettings:
    models = load_settings(args.config).models
    if args.dir is not None:
        models = models.model_copy(update={"cache_dir": args.dir})
    return models


def _list(settings: ModelSettings) -> int:
    paths = resolve_model_paths(settings)
    user = {
        "dino": settings.dino_path,
        "sam_encoder": settings.sam_encoder_path,
        "sam_decoder": settings.sam_decoder_path,
    }
    print(f"cache dir: {models_dir(settings)}")
    print(f"{'role':<12} {'state':<10} {'MB':>7}  {'path':<60} source")
    for role in ROLES:
        path = getattr(paths, role)
        state = "present" if path.is_file() else "missing"
        size = f"{path.stat().st_size / 1e6:7.1f}" if path.is_file() else f"{'-':>7}"
        source = "user file (models.*_path)" if user[role] else SOURCES[role].label()
        if not user[role] and settings.precision == "int8" and role in INT8_FILES:
            source = f"int8 copy of {source}"
        print(f"{role:<12} {state:<10} {size}  {path!s:<60} {source}")
    if settings.backend == "torch" or settings.clip_dir is not None:
        unused = " (the files above are not in use)" if settings.backend == "torch" else ""
        print(f"checkpoint directories, backend {settings.backend}, device {settings.device}{unused}:")
        for name in ("dino_dir", "sam_dir", "clip_dir"):
            path = getattr(settings, name)
            state = "-" if path is None else ("present" if Path(path).is_dir() else "missing")
            print(f"{name:<12} {state:<10} {'':>7}  {path or '-'!s}")
    return 0


def _verify(settings: ModelSettings) -> int:
    failed = 0
    for st in verify_models(settings):
        if st.ok:
            if st.role in ("dino", "sam", "clip") and st.path.is_dir():
                print(f"ok    {st.role:<12} {st.path} (checkpoint directory, loads)")
                continue
            name = default_file(st.role, settings.precision)
            kind = "user file" if st.user_file else f"default {name}, sha256 ok"
            print(f"ok    {st.role:<12} {st.path} ({kind})")
        else:
            failed += 1
            print(f"FAIL  {st.role:<12} {one_line(st.message)}", file=sys.stderr)
    return 2 if failed else 0
