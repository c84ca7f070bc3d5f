"""Running the system: `clarke demo` (the networked run on one host or three, its Foxglove viewer) and `clarke simulate` (the same motion without a network), and where each process goes.

- :mod:`orchestration.demo`: ``clarke demo``; :mod:`orchestration.demo_view`: its viewer;
- :mod:`orchestration.deploy`: the processes of a run, their hosts and their security files;
- :mod:`orchestration.simulate`: ``clarke simulate``.
"""
