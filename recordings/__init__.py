"""Recordings and their analysis: the MCAP reader and recovery, `summary.json`, the paper's figures, the Foxglove export and layout.

- :mod:`recordings.recording`: read, write (the writer of :mod:`services.recording_writer`,
  re-exported) and recover MCAP recordings;
- :mod:`recordings.summary`: the numbers of a run; :mod:`recordings.figures`: Fig. 8-10
  (matplotlib, the ``figures`` extra; :mod:`recordings.figures_optional` says what is missing);
- :mod:`recordings.foxglove_export`: ``clarke export``; :mod:`recordings.foxglove_layout`: the
  shipped Foxglove layout.

It may import ``services`` (the writer); ``services`` never imports it.
"""
