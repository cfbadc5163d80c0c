"""The game server (aiohttp): rooms, referee, relay, latency emulation, records.

Not built yet: it arrives with the networked-system issue. The referee it will host is
``game.catching.CatchField`` on the same ``game`` world model the terminals use.
"""
