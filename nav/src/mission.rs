//! GNSS waypoint missions.
