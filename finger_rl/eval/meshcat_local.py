"""`python -m finger_rl.eval.meshcat_local --parent PID`: meshcat's server, bound to 127.0.0.1 only,
that ends itself when the process that started it is gone.

meshcat 0.3.2's zmqserver binds its ZeroMQ socket to 127.0.0.1 but its web server (tornado's
app.listen(port), no address) to every interface: 0.0.0.0:7000, and it has no option to change
that. This runs the same bridge with the web server's listen() given address 127.0.0.1. It also
watches its parent: on Linux the kernel sends it SIGTERM when the parent dies
(PR_SET_PDEATHSIG), and everywhere it checks every WATCH_S seconds that its parent is still
the one that started it, so even a SIGKILLed replay leaves no server behind.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import sys
import warnings

HOST = "127.0.0.1"
WATCH_S = 0.5


def _die_with_parent(parent: int) -> None:
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        sys.exit(0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description="meshcat's server on 127.0.0.1, ending with its parent process"
    )
    parser.add_argument(
        "--parent", type=int, required=True, help="pid of the process whose life this server shares"
    )
    args = parser.parse_args(argv)
    _die_with_parent(args.parent)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))

    # a heavy dependency, imported only where it is used
    import tornado.ioloop

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # meshcat 0.3.2 imports zmq.eventloop.ioloop
        # a heavy dependency, imported only where it is used
        from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class LocalBridge(ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            listen = app.listen
            app.listen = lambda port, **kwargs: listen(port, address=HOST, **kwargs)
            return app

    bridge = LocalBridge(host=HOST)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)

    def watch():
        if os.getppid() != args.parent:
            bridge.ioloop.stop()

    tornado.ioloop.PeriodicCallback(watch, WATCH_S * 1000).start()
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
