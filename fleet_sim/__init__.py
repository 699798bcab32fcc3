"""The lockstep simulator: scenarios (``scenario``), the vehicles and ground truth without ROS
(``world``), its records and their replay (``records``), and the ``fleet_sim`` node (``node``)."""
