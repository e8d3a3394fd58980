"""Offline work on flights that have ended: campaign specs (:mod:`.campaign_spec`), their
results and statistics, a flight's ``summary.json`` (:mod:`.summary`) and the HTML
reports (``ftc report``). Runs no flight itself (the runner is
:mod:`ftc_service.harness.campaign`).
"""

__all__ = ["campaign_results", "campaign_spec", "campaign_stats", "report", "report_campaign",
           "report_flight", "report_html", "summary"]
