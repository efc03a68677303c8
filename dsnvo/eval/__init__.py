"""dsnvo.eval"""
