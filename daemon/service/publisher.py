"""The Zenoh side of the daemon: one session, a publisher per key, a liveliness token, one read-only queryable.

    api = ZenohApi(config.zenoh)
    api.open()
    api.publish("decision", decision)        # JSON on <prefix>/decision; kept as the latest on that key
    api.set_latest("status", status)         # answered to queries only
    api.close()                              # undeclare everything, then close the session

The queryable on `<prefix>/**` answers with the latest message of every key the query's selector matches
(`<prefix>/**` for everything at once: a dashboard that joins late), plus `config` and `status`. It is a
callback in a Zenoh thread, so it reads bytes already encoded on the event loop, except for the keys given
to `build_on_query`: messages that nobody subscribes to and that are costly to make (the dashboard's) are
made when a query asks for them. Nothing is subscribed: the daemon takes no input from the network.

zenoh 1.10: a process that ends with a session or a callback entity still declared hangs at exit (the
callback's thread is joined), and one whose Zenoh threads still run aborts now and then at exit. `close()`
undeclares every entity, then closes the session, and the daemon calls it before the interpreter exits.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

from daemon.core.config.schema import Zenoh
from daemon.core.errors import Atlascar2Error
from daemon.runtime.messages import KEYS, LIVELINESS_KEY, QUERY_ONLY, Message, encode

log = logging.getLogger(__name__)


class PublisherError(Atlascar2Error):
    """The Zenoh session cannot be opened with this configuration (bad endpoint, port taken, bad file)."""


def zenoh_config(settings: Zenoh) -> Any:
    """A `zenoh.Config` from the configuration's `zenoh` section (its file first, then the explicit keys)."""
    import zenoh

    try:
        config = zenoh.Config.from_file(str(settings.config_file)) if settings.config_file else zenoh.Config()
        config.insert_json5("mode", json.dumps(settings.mode))
        config.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
        config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise PublisherError(f"zenoh configuration: {exc}") from None
    return config


class ZenohApi:
    def __init__(self, settings: Zenoh) -> None:
        self.settings = settings
        self.prefix = settings.key_prefix
        self.session: Any = None
        self._publishers: dict[str, Any] = {}
        self._token: Any = None
        self._queryable: Any = None
        self._latest: dict[str, bytes] = {}
        self._lock = threading.Lock()
        self._on_query: tuple[tuple[str, ...], Callable[[], Sequence[tuple[str, Message]]]] | None = None
        self.published = 0
        self.queries = 0

    def key(self, name: str) -> str:
        return f"{self.prefix}/{name}"

    def open(self) -> None:
        import zenoh

        try:
            self.session = zenoh.open(zenoh_config(self.settings))
        except zenoh.ZError as exc:
            raise PublisherError(f"cannot open the Zenoh session (listen {list(self.settings.listen)}, connect "
                                 f"{list(self.settings.connect)}): {exc}") from None
        try:
            json_encoding = zenoh.Encoding.APPLICATION_JSON
            for name in KEYS:
                if name not in QUERY_ONLY:
                    # express: sent at once, not batched (a decision is worth most the moment it is made)
                    self._publishers[name] = self.session.declare_publisher(self.key(name), encoding=json_encoding,
                                                                            express=True)
            self._token = self.session.liveliness().declare_token(self.key(LIVELINESS_KEY))
            self._queryable = self.session.declare_queryable(f"{self.prefix}/**", self._answer)
        except BaseException:
            self.close()
            raise

    def publish(self, name: str, message: Message) -> None:
        payload = encode(message)
        with self._lock:
            self._latest[name] = payload
        publisher = self._publishers.get(name)
        if publisher is not None:
            publisher.put(payload)
            self.published += 1

    def subscribed(self, name: str) -> bool:
        """True when a subscriber matches `name`'s publisher (Zenoh's matching status)."""
        publisher = self._publishers.get(name)
        try:
            return bool(publisher is not None and publisher.matching_status.matching)
        except Exception:  # a closed session: nobody
            return False

    def set_latest(self, name: str, message: Message) -> None:
        """Keep `message` as the answer for `name` without publishing it (status, config)."""
        payload = encode(message)
        with self._lock:
            self._latest[name] = payload

    def build_on_query(self, names: tuple[str, ...], build: Callable[[], Sequence[tuple[str, Message]]]) -> None:
        """A query that matches any of `names` first calls `build()` (in Zenoh's thread: it must be thread-safe)
        and keeps the messages it returns as their keys' latest, so the answer is made now, not kept fresh
        at a cost while nobody asks."""
        self._on_query = (names, build)

    def latest(self, name: str) -> bytes | None:
        with self._lock:
            return self._latest.get(name)

    def _answer(self, query: Any) -> None:
        import zenoh

        self.queries += 1
        if self._on_query is not None:
            names, build = self._on_query
            try:
                if any(zenoh.KeyExpr(self.key(n)).intersects(query.key_expr) for n in names):
                    for name, message in build():
                        self.set_latest(name, message)
            except Exception:  # the answer goes on with what is kept
                log.exception("building %s for a query failed", ", ".join(names))
        with self._lock:
            latest = dict(self._latest)
        try:
            for name, payload in latest.items():
                key = self.key(name)
                if zenoh.KeyExpr(key).intersects(query.key_expr):
                    query.reply(key, payload, encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception:  # a query must never take the daemon down
            log.exception("answering a Zenoh query on %s failed", query.key_expr)

    def close(self) -> None:
        """Undeclare every entity, then close the session (idempotent)."""
        for entity in (self._queryable, self._token, *self._publishers.values()):
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception as exc:  # already gone with a closed session
                    log.debug("undeclare: %s", exc)
        self._queryable = self._token = None
        self._publishers.clear()
        if self.session is not None:
            try:
                self.session.close()
            finally:
                self.session = None
