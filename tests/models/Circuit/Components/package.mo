within Circuit;
package Components "Electrical components"
end Components;
