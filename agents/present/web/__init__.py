"""The pages `geomav report` writes for a browser: one self-contained HTML file each, a run's (runview)
or a study's (studyview), drawn by Plotly from data embedded in the page (page). The terminal's
tables are geomav.present.report's."""
