"""`nbs-edge sim kortex-server`: the wire-exact Kortex twin on 127.0.0.1 (TCP P, UDP P+1) until stopped."""

from __future__ import annotations

import asyncio
import contextlib
import logging

import typer


def kortex_server(
    port: int = typer.Option(10000, "--port", "-p", min=0, max=65534, help="TCP port (UDP cyclic is port + 1)"),
    host: str = typer.Option("127.0.0.1", "--host", help="bind address (loopback unless you mean otherwise)"),
    username_env: str = typer.Option("NBS_KORTEX_TWIN_USERNAME", help="environment variable with the twin's user"),
    password_env: str = typer.Option("NBS_KORTEX_TWIN_PASSWORD", help="environment variable with its password"),
    insecure: bool = typer.Option(False, "--insecure",
                                  help="serve without credentials: accept any non-empty user and password"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="log every session event"),
) -> None:
    """Serve the Kortex twin. Credentials come from the named environment variables; without them the
    twin refuses to start unless --insecure is given (then it accepts any non-empty user and password)."""
    import os

    from nbs_edge.sims.kortex_server import KortexTwinServer

    user, password = os.environ.get(username_env) or None, os.environ.get(password_env) or None
    if (user is None or password is None) and not insecure:
        typer.echo(f"error: the twin needs credentials: set ${username_env} and ${password_env}, "
                   "or pass --insecure to accept any", err=True)
        raise typer.Exit(2)

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(asctime)s %(message)s")

    async def serve() -> None:
        secure = user is not None and password is not None  # --insecure only allows running without
        server = KortexTwinServer(host, port, username=user, password=password, insecure=not secure)
        await server.start()
        mode = "credentials required" if secure else "any credentials (--insecure)"
        typer.echo(f"kortex twin on {server.host}:{server.port} (TCP) and {server.udp_port} (UDP), {mode}; "
                   "Ctrl-C stops it", err=True)
        try:
            await asyncio.Event().wait()
        finally:
            await server.stop()

    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(serve())


def register(app: typer.Typer) -> None:
    app.command("kortex-server")(kortex_server)
