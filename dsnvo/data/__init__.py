"""dsnvo.data"""
