"""The ``serial://`` URL every serial device kind takes: ``serial:///dev/<port>?key=value``.

One parser for the form the KWR75 and the piezo amplifiers share; each kind checks its own
option values (a baud rate, a model).
"""
from __future__ import annotations

import urllib.parse
from collections.abc import Sequence


def split_serial_url(url: str, who: str, forms: str, known: Sequence[str]) -> tuple[str, dict[str, str]]:
    """The device path and the options of a serial URL, without opening anything; a bare path
    (no ``://``) has no options.

    Args:
        url: the URL.
        who: the kind as messages name it ("KWR75").
        forms: the expected forms, for messages.
        known: the option keys the kind takes.

    Raises:
        ValueError: an empty URL, another scheme, a path not after ``serial://``, a malformed
            query, an unknown option or one given twice; naming it and the expected form.
    """
    if not isinstance(url, str) or not url:
        raise ValueError(f"{who} URL {url!r}: expected {forms}")
    if "://" not in url:
        return url, {}
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "serial":
        raise ValueError(f"{who} URL {url!r}: scheme {parts.scheme!r} is not served here; expected {forms}")
    if parts.netloc or not parts.path:
        raise ValueError(f"{who} URL {url!r}: the device path must follow serial:// (three slashes "
                         f"for an absolute path); expected {forms}")
    try:
        pairs = urllib.parse.parse_qsl(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
    except ValueError:
        raise ValueError(f"{who} URL {url!r}: query {parts.query!r} is malformed; expected {forms}") from None
    options: dict[str, str] = {}
    for key, value in pairs:
        if key not in known:
            raise ValueError(f"{who} URL {url!r}: unknown option {key!r} (known: {', '.join(known)}); "
                             f"expected {forms}")
        if key in options:
            raise ValueError(f"{who} URL {url!r}: option {key!r} given twice; expected {forms}")
        options[key] = value
    return parts.path, options
