"""TossingBot: the application. Rooms (see docs/ARCHITECTURE.md): ``cell`` (the cell file and the cell IO the
loop talks to), ``perception`` (heightmaps, landing tracking), ``learning`` (network, methods, labels, replay,
training), ``loop`` (Algorithm 1 and run wiring), ``analysis`` (reading run logs), ``bench`` (benchmarks) and
``cli`` (the ``tossingbot`` command)."""
