# -*- coding: utf-8 -*-
"""NAOqi backends: ``qi.Session`` or the Python 2 SDK's ``naoqi.ALProxy``, each call
with a timeout."""

from __future__ import absolute_import, division, print_function

import math
import threading

from .errors import ARGUMENT_ERROR, NAOQI_ERROR, TIMEOUT, ShimError


def parse_tcp_url(url):
    """``tcp://host:port`` -> ``(host, port)``.

    Raises:
        ShimError: anything else.
    """
    if not url.startswith("tcp://"):
        raise ShimError(
            ARGUMENT_ERROR, "NAOqi address must look like tcp://HOST:PORT, got %r" % url
        )
    return parse_host_port(url[len("tcp://") :], "NAOqi address")


def parse_host_port(text, what):
    """``HOST:PORT`` -> ``(host, port)``; IPv6 hosts in brackets."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port)
    except ValueError:
        port = -1
    if not sep or not host or not 0 <= port <= 65535:
        raise ShimError(ARGUMENT_ERROR, "%s must look like HOST:PORT, got %r" % (what, text))
    return host, port


class LateAnswer(object):
    """The end of a NAOqi call that timed out, which NAOqi may still be running: the
    ``TimeoutError`` carries it as ``late``. ``when_done(fn)`` runs ``fn()`` once the call
    has ended (answered or failed, late), at once if it has; ``fn`` runs on whichever
    thread ends the call, so it must not block."""

    def __init__(self):
        self._lock = threading.Lock()
        self._done = False
        self._callbacks = []

    def finish(self):
        with self._lock:
            self._done = True
            callbacks, self._callbacks = self._callbacks, []
        for fn in callbacks:
            fn()

    def when_done(self, fn):
        with self._lock:
            if not self._done:
                self._callbacks.append(fn)
                return
        fn()


def timeout_error(label, timeout, late):
    """The ``TimeoutError`` of a call still running (``late``: its :class:`LateAnswer`)."""
    exc = ShimError(
        TIMEOUT, "%s did not return within %.3f s; is NAOqi busy or hung?" % (label, timeout)
    )
    exc.late = late
    return exc


def run_with_timeout(fn, timeout, label):
    """``fn()`` on a helper thread; its result, or ``TimeoutError`` after ``timeout`` s.

    For NAOqi's Python 2 SDK, whose proxies have no timeout of their own. A call that
    times out keeps running on its (daemon) thread; its result is dropped, its end
    reported through the error's ``late`` (:class:`LateAnswer`).
    """
    box = {}
    done = threading.Event()
    late = LateAnswer()

    def target():
        try:
            box["result"] = fn()
        except BaseException as exc:  # handed to the caller's thread below
            box["error"] = exc
        done.set()
        late.finish()

    worker = threading.Thread(target=target, name="naoqi-call")
    worker.daemon = True
    worker.start()
    if not done.wait(timeout):
        raise timeout_error(label, timeout, late)
    if "error" in box:
        exc = box["error"]
        if isinstance(exc, ShimError):
            raise exc
        raise ShimError(NAOQI_ERROR, "%s" % (exc,))
    return box.get("result")


class QiBackend(object):
    """NAOqi through ``qi.Session`` (libqi's Python binding, Python 2 or 3)."""

    name = "qi"

    def __init__(self, url, connect_timeout):
        import qi

        self._session = qi.Session()
        try:
            self._session.connect(url, _async=True).value(int(connect_timeout * 1000))
        except RuntimeError as exc:
            raise ShimError(
                NAOQI_ERROR,
                "cannot connect to NAOqi at %s within %.1f s: %s" % (url, connect_timeout, exc),
            )
        self._services = {}
        self._lock = threading.Lock()
        self._connect_timeout = connect_timeout

    def _service(self, service):
        with self._lock:
            proxy = self._services.get(service)
        if proxy is None:
            try:
                fut = self._session.service(service, _async=True)
                proxy = fut.value(int(self._connect_timeout * 1000))
            except RuntimeError as exc:
                raise ShimError(
                    NAOQI_ERROR, "NAOqi service %s is not available: %s" % (service, exc)
                )
            with self._lock:
                self._services[service] = proxy
        return proxy

    def bind(self, service, method):
        """A ``call(args, timeout)`` for one allowlisted NAOqi method."""
        label = "%s.%s" % (service, method)
        state = {}

        def call(args, timeout):
            fn = state.get("fn")
            if fn is None:
                try:
                    fn = state["fn"] = getattr(self._service(service), method)
                except AttributeError:
                    raise ShimError(NAOQI_ERROR, "NAOqi's %s has no method %s" % (service, method))
            fut = fn(*args, _async=True)
            try:
                return fut.value(int(math.ceil(timeout * 1000)))
            except RuntimeError as exc:
                if not fut.isFinished():
                    # libqi finishes a remote call's future when NAOqi answers, cancel
                    # or not (checked: a 0.5 s call cancelled at 0.1 s ran to its end
                    # and finished the future then): that is when it is known done.
                    late = LateAnswer()
                    fut.addCallback(lambda _fut: late.finish())
                    fut.cancel()
                    raise timeout_error(label, timeout, late)
                raise ShimError(NAOQI_ERROR, "%s" % (exc,))

        return call

    def close(self):
        self._session.close()


class NaoqiProxyBackend(object):
    """NAOqi through the Python 2 SDK's ``naoqi.ALProxy``."""

    name = "naoqi"

    def __init__(self, url, connect_timeout):
        from naoqi import ALProxy

        host, port = parse_tcp_url(url)
        self._make_proxy = lambda service: ALProxy(service, host, port)
        self._proxies = {}
        self._lock = threading.Lock()
        self._connect_timeout = connect_timeout
        self._proxy("ALMotion")  # fail at start-up, not at the first command

    def _proxy(self, service):
        with self._lock:
            proxy = self._proxies.get(service)
        if proxy is None:
            proxy = run_with_timeout(
                lambda: self._make_proxy(service), self._connect_timeout, "ALProxy(%s)" % service
            )
            with self._lock:
                self._proxies[service] = proxy
        return proxy

    def bind(self, service, method):
        """A ``call(args, timeout)`` for one allowlisted NAOqi method."""
        label = "%s.%s" % (service, method)

        def call(args, timeout):
            try:
                fn = getattr(self._proxy(service), method)
            except AttributeError:
                raise ShimError(NAOQI_ERROR, "NAOqi's %s has no method %s" % (service, method))
            return run_with_timeout(lambda: fn(*args), timeout, label)

        return call

    def close(self):
        pass


def connect_naoqi(url, backend, connect_timeout):
    """The NAOqi backend: ``qi`` where importable (or asked for), else ``naoqi.ALProxy``."""
    if backend in ("auto", "qi"):
        try:
            import qi  # noqa: F401
        except ImportError:
            if backend == "qi":
                raise ShimError(ARGUMENT_ERROR, "--backend qi, but the qi module is missing")
        else:
            return QiBackend(url, connect_timeout)
    try:
        import naoqi  # noqa: F401
    except ImportError:
        raise ShimError(
            ARGUMENT_ERROR,
            "neither the qi nor the naoqi module can be imported; is this NAOqi's Python?",
        )
    return NaoqiProxyBackend(url, connect_timeout)
