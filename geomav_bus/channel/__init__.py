"""A shared 802.11 broadcast medium, in small pure parts composed in one place (as ns-3's wifi
module is): the PHY's timing and airtime (phy), the propagation chain and its fading (propagation),
the broadcast MAC that turns enqueue instants into on-air intervals (mac), the receivers' PHY that
turns received power and interference into a verdict (reception), and the settings, the `[channel]`
table of a fault file (settings). wifi composes them into a medium (geomav.bus.medium)."""
