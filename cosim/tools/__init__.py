"""The tools: the ``flexcosim`` command and what it runs besides experiments.

``cli`` is the command line; ``check`` the FMI compliance checks of any FMU;
``bench`` the speed measurements; ``readme`` writes generated tables into
the documentation's Markdown pages.
"""
