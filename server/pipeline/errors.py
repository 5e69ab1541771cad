"""Errors the pipeline raises. Each message is one clear line a user can act on."""


def one_line(exc: BaseException | str, *, typed: bool = False) -> str:
    """An exception (or a message) as one line: its text with line breaks folded, else its type's name.

    typed: "Type: text", for an error nobody raised on purpose (its type says what failed).
    """
    text = " ".join(str(exc).split())
    if isinstance(exc, str) or not (typed or not text):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def first_line(exc: BaseException) -> str:
    """An exception's first line of text (at most 300 characters), else its type's name: for errors from
    libraries whose messages run to many lines (onnxruntime, torch, transformers)."""
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:300]


class PipelineError(Exception):
    """Base class of every error the vision pipeline raises on purpose."""


class ModelError(PipelineError):
    """A model file is missing, corrupt or of the wrong kind. The message names the fixing command."""


class QueryError(PipelineError, ValueError):
    """An operator query is malformed: a click outside the frame, an empty box, an unreadable template."""


class SourceError(PipelineError):
    """A frame source cannot be opened or read."""


class UnsupportedQueryError(QueryError):
    """A query kind with no backend installed (for now: text)."""
