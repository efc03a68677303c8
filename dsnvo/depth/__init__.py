"""dsnvo.depth"""
