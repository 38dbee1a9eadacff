"""The servo: its equations written once (plain and compiled), and the state layouts."""
