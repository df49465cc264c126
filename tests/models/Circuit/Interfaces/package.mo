within Circuit;
package Interfaces "Connectors and partial models"
end Interfaces;
