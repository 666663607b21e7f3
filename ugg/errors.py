"""The one error type that means "the input is wrong", and so exit status 2.

Everything the project refuses on purpose (an argument, a spec, a file or a
checkpoint given to it, a request that contradicts what ROOT holds) raises
``BadInput`` (or ``UnknownName``, an unknown registry id or key): the CLI maps
them to exit status 2 with their one-line message. Any other exception, a
``ValueError`` or ``KeyError`` from a dependency or a damaged file under ROOT
(``SchemaError``, ``ManifestError``) included, is an internal error: exit
status 1 with a ``--debug`` hint. Both subclass the built-in types, so
``except ValueError`` / ``except KeyError`` keep catching them.
"""

from __future__ import annotations


class BadInput(ValueError):
    """The caller's input is wrong; the message says what and how to fix it, in one line."""


class UnknownName(BadInput, KeyError):
    """A name (a registry id, a column, an object) that is not known; the message lists the known ones."""

    def __str__(self) -> str:
        # KeyError quotes its argument; the message is a sentence.
        return str(self.args[0]) if self.args else ""
