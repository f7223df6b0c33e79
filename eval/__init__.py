"""The evaluation harness shared by every controller: episodes, metrics, tables, figures."""
