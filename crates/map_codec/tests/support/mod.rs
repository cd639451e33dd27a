pub mod localisation;
