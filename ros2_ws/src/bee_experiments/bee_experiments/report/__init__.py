"""Reports of the lab's flight experiments: ``summary.json``, ``report.md`` and figures in the paper's style.

One module per concern; this package re-exports what the campaign, the sessions and the tests use:

* :mod:`.records`: result records and summaries (:class:`AttemptResult`, :class:`TrimFlightResult`,
  :class:`CampaignSummary`, :class:`FlightSeries`, :class:`ExperimentSummary`), error statistics, extraction
  from flight records, and their JSON (``summary.json``, documented in ``docs/summary-json.md``).
* :mod:`.table`: the live console table (:func:`table_header`, :func:`attempt_line`).
* :mod:`.markdown`: the text of ``report.md`` (the campaign's story, attempt and iteration tables).
* :mod:`.figures`: the figures (13, 14, 16, the |delta| trend; 8 and 11), matplotlib without pyplot.
* :mod:`.write`: :func:`write_campaign_report`, :func:`write_hover_report`, :func:`write_track_report`,
  :func:`write_trim_report`: figures, report.md, then summary.json, each file atomically.
"""
from bee_experiments.report.figures import BODY_LENGTH_M
from bee_experiments.report.markdown import attempts_markdown, realtime_loop_md
from bee_experiments.report.records import (CONTROLLER_LABELS, EXPERIMENTS,
                                            REFERENCE_START_OFFSET_M, SUMMARY_FORMAT, AttemptResult,
                                            AttemptTrajectory, CampaignSummary, ErrorStats, ExperimentSummary,
                                            FlightSeries, TrimFlightResult, attempt_trajectory_from_record,
                                            attempts_from_summary, error_stats, load_summary, rms_per_axis,
                                            trim_flight_from_record)
from bee_experiments.report.table import attempt_line, table_header
from bee_experiments.report.write import (write_campaign_report, write_hover_report, write_track_report,
                                          write_trim_report)

__all__ = ["BODY_LENGTH_M", "CONTROLLER_LABELS", "EXPERIMENTS", "REFERENCE_START_OFFSET_M", "SUMMARY_FORMAT",
           "AttemptResult", "AttemptTrajectory", "CampaignSummary", "ErrorStats", "ExperimentSummary",
           "FlightSeries", "TrimFlightResult", "attempt_line", "attempt_trajectory_from_record",
           "attempts_from_summary", "attempts_markdown", "error_stats", "load_summary", "realtime_loop_md",
           "rms_per_axis", "table_header", "trim_flight_from_record", "write_campaign_report",
           "write_hover_report", "write_track_report", "write_trim_report"]
