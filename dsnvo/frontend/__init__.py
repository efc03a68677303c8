"""dsnvo.frontend"""
