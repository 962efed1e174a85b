"""The one period timeline that joins the LLC and the HLC on a virtual clock (`driver`), and
the line ends it joins them over (`line_ends`)."""
