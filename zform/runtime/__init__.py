"""zform.runtime"""
