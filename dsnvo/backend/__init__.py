"""dsnvo.backend"""
