"""The node's log: the core's ``logging`` records (model compilation) forwarded to it."""

import logging

from .messages import escape


class LogBridge(logging.Handler):
    """Forward the core's ``logging`` records (model compilation) to the node's log."""

    def __init__(self, logger):
        super().__init__(logging.INFO)
        self._logger = logger

    def emit(self, record):
        text = escape(record.getMessage())
        if record.levelno >= logging.ERROR:
            self._logger.error(text)
        elif record.levelno >= logging.WARNING:
            self._logger.warning(text)
        else:
            self._logger.info(text)
