# No decoder (the default): training and planning cost exactly what they cost without one.
name: none
