# A viewing direction around the object, in degrees.
float64 azimuth_deg
float64 elevation_deg
