"""``phongfit server start|stop|status``: a resident process that runs forwarded commands
(:mod:`.daemon`), the thin client the ``phongfit`` command uses while one runs
(:mod:`.client`), and their socket and wire format (:mod:`.protocol`).  Nothing here
imports JAX except :mod:`.daemon`, which only the server process loads."""
