"""``tumourmimic console``: the operator console in the browser."""

from __future__ import annotations

import click

from tumourmimic.cli.options import io_option, valves_option
from tumourmimic.errors import ControllerParameterError


@click.command("console")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to bind; any other than loopback needs --token.")
@click.option("--port", type=click.IntRange(0, 65535), default=8050, show_default=True,
              help="Port to listen on.")
@click.option("--results", "results_dir", default="results", show_default=True,
              metavar="DIR", help="Results folder: every run gets a sub-folder here.")
@click.option("--token", metavar="T", help="Shared secret the page asks for (required with "
              "a --host other than loopback).")
@io_option("Run on the plant behind this I/O box (tumourmimic twin serve, or the rig's "
           "box; docs/io-protocol.md) instead of the digital twin.")
@valves_option("Valve map for the cascaded controller (tumourmimic identify --out FILE); "
               "without it the valves are identified on the plant (with --io: over the "
               "link).")
def console(host: str, port: int, results_dir: str, token: str | None, io_url: str | None,
            valves_path: str | None) -> None:
    """Serve the operator console (motion, run, results) on http://HOST:PORT.

    Runs go to the digital twin (paced to real time for the display), or with --io to the
    I/O box, each in a worker process. Needs the optional extra: pip install
    "tumourmimic[console]".
    """
    from tumourmimic.console.access import needs_token
    from tumourmimic.realtime.protocol import parse_url

    if io_url is not None:
        try:
            parse_url(io_url)
        except ValueError as exc:
            raise ControllerParameterError(str(exc), source="--io") from None
    if valves_path is not None:
        from tumourmimic.control.valve_map import check_map_fits_rig, load_valve_map
        from tumourmimic.rig import load_rig

        check_map_fits_rig(load_valve_map(valves_path), load_rig(), valves_path)

    if needs_token(host) and not token:
        raise ControllerParameterError(
            f"binding to {host} needs --token (a shared secret the page asks for); "
            "without it use --host 127.0.0.1", source="--host")
    if token is not None and len(token) < 8:
        raise ControllerParameterError("use at least 8 characters", source="--token")
    try:
        import nicegui  # noqa: F401
    except ImportError:
        raise ControllerParameterError(
            "the console needs NiceGUI: pip install \"tumourmimic[console]\"",
            source="console") from None
    from tumourmimic.console.app import serve

    plant = f"plant: I/O box {io_url}" if io_url else "plant: digital twin"
    click.echo(f"tumourmimic console on http://{host}:{port}/ (results in {results_dir}; "
               f"{plant}); Ctrl-C ends it", err=True)
    serve(results_dir, host=host, port=port, token=token, io_url=io_url,
          valves_path=valves_path)
