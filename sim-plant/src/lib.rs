//! sim-plant: a simulator of the IFAPA/UAL 80 m² open raceway photobioreactor.
