"""zform.control"""
