"""Errors the pipeline raises. Each message is one clear line a user can act on."""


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
