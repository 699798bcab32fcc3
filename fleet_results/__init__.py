"""What a finished mission's files become: the figure (``figure``), the GIF (``animate``), the
agents' solve times (``solve_times``), the Table 3 aggregation (``campaign``) and the
``fleet-plot`` command (``cli``).  Files in, files out: no ROS here."""
