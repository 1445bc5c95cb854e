vehicle: {wheelbase_m: 2.6}
