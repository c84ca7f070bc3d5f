"""The network test bench: hosts as network namespaces, the delay and fault proxy between them, and the proxy's own overhead.

- :mod:`testbed.hosts`: three hosts (robot, ops, viewer) as network namespaces;
- :mod:`testbed.delay_proxy`: delay, loss and cuts on a link (``python -m testbed.delay_proxy``),
  on the engine :mod:`testbed.proxy_engine`;
- :mod:`testbed.bench_proxy`: what the proxy itself costs.
"""
